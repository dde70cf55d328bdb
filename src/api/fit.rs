//! The JSON of `lensfit fit` and `POST /v1/lenses` (DESIGN.md, "Contracts").
//!
//! Owns the serde DTOs and their construction, by hand, from the library's plain types
//! ([`MeshStats`], the index of refraction, a list of [`LensFit`]s). The contract's fields
//! come first in each object; the extra fields after them (`axis_ambiguous`, `v1`/`v2`,
//! the per-surface fits, …) are additions the contract welcomes.

use serde::{Deserialize, Serialize};

use crate::decompose::{Budget, Decomposition, Domain, DomainError, DomainKind};
use crate::fit::{LensFit, SurfaceFit};
use crate::math::Vec3;
use crate::mesh::MeshStats;

/// The whole answer: the mesh, the index of refraction used, one entry per lens domain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitResponse {
    /// What the mesh is.
    pub mesh: MeshDto,
    /// The index of refraction given to every lens.
    pub ior: f64,
    /// The lens domains, in order.
    pub domains: Vec<DomainDto>,
    /// The error budget the mesh was split under; absent for a single fitted lens
    /// (extra).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget: Option<BudgetDto>,
    /// Every domain meets the budget (extra).
    #[serde(default = "yes")]
    pub meets_budget: bool,
    /// `max_domains` stopped the splitting while some domain was outside the budget
    /// (extra).
    #[serde(default)]
    pub limited: bool,
    /// Why the splitting stopped: `"budget"` (every domain meets it), `"max_domains"`
    /// or `"resolution"` (the domains outside the budget are too small to split);
    /// absent for a single fitted lens (extra).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stopped_by: Option<String>,
    /// For each triangle of the mesh, the id of its domain; present on request
    /// (`--assignments`) (extra).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub assignments: Option<Vec<u32>>,
}

fn yes() -> bool {
    true
}

/// The error budget of a decomposition (extra).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BudgetDto {
    /// Optical tolerance, radians.
    pub tolerance: f64,
    /// Geometric tolerance, a fraction of the object's size; `null` for none.
    pub geometric_tolerance: Option<f64>,
    /// Most domains allowed.
    pub max_domains: usize,
}

/// How far a domain's lens is from its faces (extra; see [`DomainError`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DomainErrorDto {
    /// The optical error the tolerance bounds (95% of the flux), radians.
    pub optical: f64,
    /// Flux-weighted RMS ray deviation, radians.
    pub optical_rms: f64,
    /// Largest ray deviation of a face the axial bundle meets, radians.
    pub optical_max: f64,
    /// The geometric error the geometric tolerance bounds, a fraction of the size.
    pub geometric: f64,
    /// Area-weighted RMS distance to the lens, world units.
    pub geometric_rms: f64,
    /// Largest distance to the lens, world units.
    pub geometric_max: f64,
    /// Probe rays crossing the domain, which the optical errors are measured on.
    #[serde(default)]
    pub rays: usize,
    /// Share of those rays the caps cannot carry out of the glass (counted apart).
    #[serde(default)]
    pub uncarried: f64,
}

/// Mesh counts and bounds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeshDto {
    /// Vertex positions.
    pub vertices: usize,
    /// Triangles kept after validation.
    pub triangles: usize,
    /// Closed and edge-manifold.
    pub watertight: bool,
    /// Axis-aligned bounds of the referenced vertices.
    pub bounds: BoundsDto,
    /// Watertight and consistently wound (extra).
    pub oriented: bool,
    /// Zero-area triangles dropped by validation (extra).
    pub dropped_degenerate: usize,
}

/// An axis-aligned box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoundsDto {
    /// Minimum corner.
    pub min: [f64; 3],
    /// Maximum corner.
    pub max: [f64; 3],
}

/// One lens domain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DomainDto {
    /// Index of the domain.
    pub id: usize,
    /// Triangles in the domain.
    pub triangles: usize,
    /// The fitted lens.
    pub lens: LensDto,
    /// How well it fits.
    pub fit: FitDto,
    /// The axis was chosen by convention in a degenerate eigenspace (a round object
    /// with no incident direction to resolve it) (extra).
    pub axis_ambiguous: bool,
    /// The axis was resolved by the incident direction (extra).
    pub axis_from_incident: bool,
    /// Eigenvalues of the area covariance, ascending, world units² (extra).
    pub eigenvalues: [f64; 3],
    /// `"lens"` (two surfaces) or `"shell"` (one surface: an open sheet or one side
    /// of a thin shell, `rho1 = rho2`, `thickness = 0`) (extra).
    #[serde(default = "lens_kind")]
    pub kind: String,
    /// The domain's errors are within the budget (extra).
    #[serde(default = "yes")]
    pub meets_budget: bool,
    /// The domain's errors; absent for a single fitted lens (extra).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<DomainErrorDto>,
}

fn lens_kind() -> String {
    DomainKind::Lens.name().to_string()
}

impl From<&DomainError> for DomainErrorDto {
    fn from(e: &DomainError) -> DomainErrorDto {
        DomainErrorDto {
            optical: e.optical,
            optical_rms: e.optical_rms,
            optical_max: e.optical_max,
            geometric: e.geometric,
            geometric_rms: e.geometric_rms,
            geometric_max: e.geometric_max,
            rays: e.rays,
            uncarried: e.uncarried,
        }
    }
}

/// A lens placed in the world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LensDto {
    /// Origin of the lens frame (on the principal plane).
    pub center: [f64; 3],
    /// Optical axis, unit, the direction light travels.
    pub axis: [f64; 3],
    /// Principal plane `[a, b, c, d]`, `ax + by + cz + d = 0`, `(a, b, c)` = axis.
    pub plane: [f64; 4],
    /// World → lens rotation; rows are the lens axes in world coordinates.
    pub rotation: [[f64; 3]; 3],
    /// Curvature of surface 1 (met first).
    pub rho1: f64,
    /// Curvature of surface 2 (met last).
    pub rho2: f64,
    /// `v2 − v1`.
    pub thickness: f64,
    /// Semi-aperture.
    pub aperture: f64,
    /// Vertex 1 in world coordinates.
    pub vertex1: [f64; 3],
    /// Vertex 2 in world coordinates.
    pub vertex2: [f64; 3],
    /// The paraxial matrix of eq. 6–8.
    pub paraxial: ParaxialDto,
    /// Effective focal length; `null` for an afocal lens.
    pub focal_length: Option<f64>,
    /// Lens-frame `z` of vertex 1 (extra).
    pub v1: f64,
    /// Lens-frame `z` of vertex 2 (extra).
    pub v2: f64,
    /// Index of refraction (extra).
    pub ior: f64,
}

/// `A' = αA + βS`, `S' = γA + δS`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParaxialDto {
    /// α.
    pub alpha: f64,
    /// β.
    pub beta: f64,
    /// γ.
    pub gamma: f64,
    /// δ.
    pub delta: f64,
}

/// Fit residuals, geometric distances in world units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitDto {
    /// Area-weighted RMS distance of the surface points to their spheres.
    pub rms: f64,
    /// Largest distance of a surface point to its sphere.
    pub max: f64,
    /// Points on surface 1 and surface 2.
    pub points: [usize; 2],
    /// Triangles on surface 1 and surface 2 (extra).
    pub surface_triangles: [usize; 2],
    /// Triangles on the rim, in neither surface (extra).
    pub rim_triangles: usize,
    /// Per-surface detail (extra).
    pub surfaces: [SurfaceDto; 2],
}

/// One fitted surface (extra).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SurfaceDto {
    /// Curvature.
    pub rho: f64,
    /// Lens-frame `z` of the vertex.
    pub z0: f64,
    /// RMS geometric distance.
    pub rms: f64,
    /// Largest geometric distance.
    pub max: f64,
    /// Points fitted.
    pub points: usize,
    /// Area the points stand for.
    pub area: f64,
    /// Solver iterations.
    pub iterations: usize,
}

fn arr(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

impl From<&MeshStats> for MeshDto {
    fn from(s: &MeshStats) -> MeshDto {
        MeshDto {
            vertices: s.vertices,
            triangles: s.triangles,
            watertight: s.watertight,
            bounds: BoundsDto {
                min: arr(&s.min),
                max: arr(&s.max),
            },
            oriented: s.oriented,
            dropped_degenerate: s.dropped_degenerate,
        }
    }
}

impl From<&SurfaceFit> for SurfaceDto {
    fn from(f: &SurfaceFit) -> SurfaceDto {
        SurfaceDto {
            rho: f.rho,
            z0: f.z0,
            rms: f.rms,
            max: f.max,
            points: f.points,
            area: f.weight,
            iterations: f.iterations,
        }
    }
}

impl DomainDto {
    /// The DTO of domain `id`.
    pub fn new(id: usize, fit: &LensFit) -> DomainDto {
        let l = &fit.lens;
        let r = &l.rotation;
        let transfer = l.paraxial();
        DomainDto {
            id,
            triangles: fit.triangles,
            lens: LensDto {
                center: arr(&l.center),
                axis: arr(&l.axis()),
                plane: l.plane(),
                rotation: [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]),
                rho1: l.rho1,
                rho2: l.rho2,
                thickness: l.thickness,
                aperture: l.aperture,
                vertex1: arr(&l.vertex1()),
                vertex2: arr(&l.vertex2()),
                paraxial: ParaxialDto {
                    alpha: transfer.alpha,
                    beta: transfer.beta,
                    gamma: transfer.gamma,
                    delta: transfer.delta,
                },
                focal_length: l.focal_length(),
                v1: l.v1,
                v2: l.v2(),
                ior: l.ior,
            },
            fit: FitDto {
                rms: fit.quality.rms,
                max: fit.quality.max,
                points: fit.quality.points,
                surface_triangles: fit.quality.triangles,
                rim_triangles: fit.quality.rim_triangles,
                surfaces: [(&fit.surfaces[0]).into(), (&fit.surfaces[1]).into()],
            },
            axis_ambiguous: fit.axis_ambiguous,
            axis_from_incident: fit.axis_from_incident,
            eigenvalues: fit.eigenvalues,
            kind: lens_kind(),
            meets_budget: true,
            error: None,
        }
    }

    /// The DTO of a lens domain of a decomposition.
    pub fn from_domain(d: &Domain) -> DomainDto {
        DomainDto {
            triangles: d.faces.len(),
            kind: d.kind.name().to_string(),
            meets_budget: d.meets_budget,
            error: Some((&d.error).into()),
            ..DomainDto::new(d.id, &d.fit)
        }
    }
}

impl FitResponse {
    /// The first number of the answer that is not finite, by its JSON path
    /// (`domains[0].lens.paraxial.gamma`), if any: JSON has no infinity or NaN, so an
    /// answer with one must be refused rather than printed with `null` in its place.
    pub fn first_non_finite(&self) -> Option<String> {
        let mut out = None;
        let mut check = |path: &dyn Fn() -> String, values: &[f64]| {
            if out.is_none() && values.iter().any(|v| !v.is_finite()) {
                out = Some(path());
            }
        };
        check(&|| "ior".into(), &[self.ior]);
        check(&|| "mesh.bounds.min".into(), &self.mesh.bounds.min);
        check(&|| "mesh.bounds.max".into(), &self.mesh.bounds.max);
        if let Some(b) = &self.budget {
            check(&|| "budget.tolerance".into(), &[b.tolerance]);
            check(
                &|| "budget.geometric_tolerance".into(),
                b.geometric_tolerance.as_slice(),
            );
        }
        for (i, d) in self.domains.iter().enumerate() {
            let l = &d.lens;
            let at = |f: &str| format!("domains[{i}].{f}");
            check(&|| at("lens.center"), &l.center);
            check(&|| at("lens.axis"), &l.axis);
            check(&|| at("lens.plane"), &l.plane);
            check(&|| at("lens.rotation"), l.rotation.as_flattened());
            check(
                &|| at("lens"),
                &[l.rho1, l.rho2, l.thickness, l.aperture, l.v1, l.v2, l.ior],
            );
            check(&|| at("lens.vertex1"), &l.vertex1);
            check(&|| at("lens.vertex2"), &l.vertex2);
            let p = &l.paraxial;
            check(
                &|| at("lens.paraxial"),
                &[p.alpha, p.beta, p.gamma, p.delta],
            );
            check(&|| at("lens.focal_length"), l.focal_length.as_slice());
            check(&|| at("fit"), &[d.fit.rms, d.fit.max]);
            for (k, sf) in d.fit.surfaces.iter().enumerate() {
                check(
                    &|| at(&format!("fit.surfaces[{k}]")),
                    &[sf.rho, sf.z0, sf.rms, sf.max, sf.area],
                );
            }
            check(&|| at("eigenvalues"), &d.eigenvalues);
            if let Some(e) = &d.error {
                check(
                    &|| at("error"),
                    &[
                        e.optical,
                        e.optical_rms,
                        e.optical_max,
                        e.geometric,
                        e.geometric_rms,
                        e.geometric_max,
                    ],
                );
            }
        }
        out
    }

    /// The answer for a mesh with `stats`, lenses of index `ior`, and the fitted domains.
    pub fn new(stats: &MeshStats, ior: f64, fits: &[LensFit]) -> FitResponse {
        FitResponse {
            mesh: stats.into(),
            ior,
            domains: fits
                .iter()
                .enumerate()
                .map(|(id, f)| DomainDto::new(id, f))
                .collect(),
            budget: None,
            meets_budget: true,
            limited: false,
            stopped_by: None,
            assignments: None,
        }
    }

    /// The answer for a mesh with `stats` split into the domains of `d` under
    /// `budget` (`None`: one lens per separate solid, no budget), lenses of index `ior`;
    /// with `assignments`, the face → domain map too.
    pub fn from_decomposition(
        stats: &MeshStats,
        ior: f64,
        d: &Decomposition,
        budget: Option<&Budget>,
        assignments: bool,
    ) -> FitResponse {
        FitResponse {
            mesh: stats.into(),
            ior,
            domains: d.domains.iter().map(DomainDto::from_domain).collect(),
            budget: budget.map(|b| BudgetDto {
                tolerance: b.tolerance,
                geometric_tolerance: b.geometric,
                max_domains: b.max_domains,
            }),
            meets_budget: d.meets_budget(),
            limited: d.limited(),
            stopped_by: budget.map(|_| d.stopped.name().to_string()),
            assignments: assignments.then(|| d.assignment.clone()),
        }
    }
}
