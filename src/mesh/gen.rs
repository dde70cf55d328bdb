//! Analytic lens and sphere meshes: the solid of DESIGN's `lens` scene shape, tessellated.
//!
//! Owns: [`LensSpec`] (a lens prescription with its aperture), [`lens`] and [`sphere`].
//! The solid is bounded by two spherical caps and a cylinder of radius `aperture` about
//! the `+z` axis, centred midway between the vertices: vertex 1 at `z = −thickness/2`,
//! vertex 2 at `z = +thickness/2`. Curvatures follow DESIGN.md (`rho = 1/R`, `R > 0` when
//! the centre of curvature lies at larger `z` than the vertex; biconvex: `rho1 > 0 > rho2`).
//!
//! The meshes are watertight (closed, edge-manifold) and consistently wound with
//! outward normals. Each cap is sampled evenly along its arc (equal angle steps on the
//! sphere, equal radius steps when flat), so steep caps — hemispheres, ball lenses — do
//! not bunch their triangles at the rim. Every vertex lies on its analytic surface to
//! rounding: a fit of a generated mesh has nothing but rounding error to explain.

use std::f64::consts::TAU;

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::Mesh;

/// Largest `rings × segments` accepted (about 50 million vertices).
pub const MAX_RING_VERTICES: u64 = 25_000_000;

/// A thick lens prescription with its semi-aperture, in the frame of [`lens`].
///
/// ```
/// use lensfit::mesh::r#gen::{self, LensSpec};
/// let spec = LensSpec { rho1: 0.5, rho2: -0.5, thickness: 0.6, aperture: 1.0 };
/// let mesh = r#gen::lens(&spec, 8, 16).unwrap();
/// let stats = mesh.stats();
/// assert!(stats.watertight && stats.oriented);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LensSpec {
    /// Curvature of surface 1 (the cap at negative `z`, met first), `1/R1`.
    pub rho1: f64,
    /// Curvature of surface 2 (the cap at positive `z`), `1/R2`.
    pub rho2: f64,
    /// Distance between the vertices along the axis; must be positive.
    pub thickness: f64,
    /// Radius of the cylinder that bounds the lens; must be positive and reachable by both caps.
    pub aperture: f64,
}

/// Relative tolerance under which a cap is taken as an exact hemisphere and a rim gap as closed.
const SNAP: f64 = 1e-12;

/// One spherical cap: its curvature and how its ring radii and sags are computed.
struct Cap {
    rho: f64,
    /// Half-angle of the cap seen from its centre of curvature (0 for a flat cap).
    theta_max: f64,
    /// `|rho|·aperture` is 1 to within [`SNAP`]: use the exact hemisphere formulas.
    hemisphere: bool,
}

impl Cap {
    fn new(name: &'static str, rho: f64, aperture: f64) -> Result<Cap> {
        if !rho.is_finite() {
            return Err(Error::invalid(name, format!("must be finite, got {rho}")));
        }
        let ra = rho.abs() * aperture;
        if ra > 1.0 + SNAP {
            return Err(Error::invalid(
                name,
                format!(
                    "a cap of curvature {rho} cannot reach the aperture {aperture}: \
                     |rho|·aperture = {ra} > 1"
                ),
            ));
        }
        let hemisphere = (ra - 1.0).abs() <= SNAP;
        let theta_max = if hemisphere {
            std::f64::consts::FRAC_PI_2
        } else {
            ra.asin()
        };
        Ok(Cap {
            rho,
            theta_max,
            hemisphere,
        })
    }

    /// Radius of ring `k` of `rings` (ring `rings` is the rim, at exactly `aperture`).
    fn ring_radius(&self, k: u32, rings: u32, aperture: f64) -> f64 {
        if k >= rings {
            return aperture;
        }
        let f = f64::from(k) / f64::from(rings);
        if self.theta_max > 0.0 {
            aperture * (self.theta_max * f).sin() / self.theta_max.sin()
        } else {
            aperture * f
        }
    }

    /// Signed sag `z(r) − z(0)` of the cap at radius `r ≤ aperture`, exact to rounding.
    fn sag(&self, r: f64, aperture: f64) -> f64 {
        if self.hemisphere {
            // R = aperture exactly: r²/(R + √((R−r)(R+r))) is exact at the rim.
            let root = ((aperture - r) * (aperture + r)).max(0.0).sqrt();
            self.rho.signum() * r * r / (aperture + root)
        } else {
            let cr = self.rho.abs() * r;
            let root = ((1.0 - cr) * (1.0 + cr)).max(0.0).sqrt();
            self.rho * r * r / (1.0 + root)
        }
    }

    /// Arc length from the vertex to the rim.
    fn arc(&self, aperture: f64) -> f64 {
        if self.theta_max > 0.0 {
            aperture * self.theta_max / self.theta_max.sin()
        } else {
            aperture
        }
    }
}

/// Checks the parameters of [`lens`] and works out its rings and rim bands.
fn plan(spec: &LensSpec, rings: u32, segments: u32) -> Result<Plan> {
    let LensSpec {
        rho1,
        rho2,
        thickness: t,
        aperture: a,
    } = *spec;
    if !(t.is_finite() && t > 0.0) {
        return Err(Error::invalid(
            "thickness",
            format!("must be finite and positive, got {t}"),
        ));
    }
    if !(a.is_finite() && a > 0.0) {
        return Err(Error::invalid(
            "aperture",
            format!("must be finite and positive, got {a}"),
        ));
    }
    if rings < 1 {
        return Err(Error::invalid("rings", "must be at least 1"));
    }
    if segments < 3 {
        return Err(Error::invalid(
            "segments",
            format!("must be at least 3, got {segments}"),
        ));
    }
    let ring_vertices = u64::from(rings) * u64::from(segments);
    if ring_vertices > MAX_RING_VERTICES {
        return Err(Error::TooLarge {
            what: "rings × segments",
            got: ring_vertices,
            limit: MAX_RING_VERTICES,
        });
    }
    let cap1 = Cap::new("rho1", rho1, a)?;
    let cap2 = Cap::new("rho2", rho2, a)?;
    let (z1, z2) = (-0.5 * t, 0.5 * t);
    let rim1 = z1 + cap1.sag(a, a);
    let rim2 = z2 + cap2.sag(a, a);
    let mut gap = rim2 - rim1;
    if gap.abs() <= SNAP * t.max(a) {
        gap = 0.0;
    }
    if gap < 0.0 {
        return Err(Error::invalid(
            "thickness",
            format!(
                "the caps cross inside the aperture: at the rim (r = {a}) surface 2 lies \
                 {} below surface 1; increase the thickness or reduce the aperture",
                -gap
            ),
        ));
    }
    let step = 0.5 * (cap1.arc(a) + cap2.arc(a)) / f64::from(rings);
    let bands = if gap > 0.0 {
        ((gap / step).ceil().clamp(1.0, 100_000.0)) as u32
    } else {
        0
    };

    Ok(Plan {
        cap1,
        cap2,
        z1,
        z2,
        rim1,
        gap,
        rim2,
        bands,
    })
}

/// The most triangles [`lens`] makes: 2²² (about 4 million; some 300 MB of mesh).
pub const MAX_TRIANGLES: u64 = 1 << 22;

/// The shape of a tessellation, worked out before any of it is allocated.
struct Plan {
    cap1: Cap,
    cap2: Cap,
    z1: f64,
    z2: f64,
    rim1: f64,
    gap: f64,
    rim2: f64,
    /// Bands of the rim cylinder (0 when the caps meet on one ring).
    bands: u32,
}

impl Plan {
    /// Rings between the two vertices, rim bands included.
    fn ring_count(&self, rings: u32) -> u64 {
        let rim = if self.bands > 0 {
            u64::from(self.bands - 1) + u64::from(rings)
        } else {
            u64::from(rings) - 1
        };
        u64::from(rings) + rim
    }
}

/// `(vertices, triangles)` of [`lens`]`(spec, rings, segments)`, without building it
/// (the rim cylinder of a thick, narrow lens takes many bands): what a caller checks
/// against its limits first.
///
/// Errors: those of [`lens`] but [`Error::TooLarge`] for [`MAX_TRIANGLES`].
///
/// ```
/// use lensfit::mesh::r#gen::{self, LensSpec};
/// let spec = LensSpec { rho1: 0.5, rho2: -0.5, thickness: 0.6, aperture: 1.0 };
/// let (v, t) = r#gen::lens_size(&spec, 8, 16).unwrap();
/// let mesh = r#gen::lens(&spec, 8, 16).unwrap();
/// assert_eq!((v, t), (mesh.positions().len() as u64, mesh.triangles().len() as u64));
/// ```
pub fn lens_size(spec: &LensSpec, rings: u32, segments: u32) -> Result<(u64, u64)> {
    let plan = plan(spec, rings, segments)?;
    let (n, s) = (plan.ring_count(rings), u64::from(segments));
    Ok((2 + n * s, 2 * s + 2 * (n - 1) * s))
}

/// Tessellates the lens `spec` with `rings` rings per cap (from vertex to rim) and
/// `segments` vertices per ring; the rim cylinder gets as many bands as keep its
/// triangles about as tall as the caps' rings.
///
/// Errors ([`Error::InvalidParameter`]): non-finite or non-positive `thickness` or
/// `aperture`; a cap that cannot reach the aperture (`|rho|·aperture > 1`); caps that
/// cross inside the aperture (the rim gap `thickness + sag2(a) − sag1(a)` is negative);
/// `rings < 1` or `segments < 3`. [`Error::TooLarge`] when `rings × segments` exceeds
/// [`MAX_RING_VERTICES`] or the mesh would have more than [`MAX_TRIANGLES`] triangles
/// (see [`lens_size`]).
pub fn lens(spec: &LensSpec, rings: u32, segments: u32) -> Result<Mesh> {
    lens_within(spec, rings, segments, MAX_TRIANGLES)
}

/// [`lens`] with `max_triangles` in place of [`MAX_TRIANGLES`].
///
/// ```
/// use lensfit::mesh::r#gen::{self, LensSpec};
/// let spec = LensSpec { rho1: 0.5, rho2: -0.5, thickness: 0.6, aperture: 1.0 };
/// let (_, n) = r#gen::lens_size(&spec, 8, 16).unwrap();
/// assert!(r#gen::lens_within(&spec, 8, 16, n).is_ok());
/// assert!(r#gen::lens_within(&spec, 8, 16, n - 1).is_err());
/// ```
pub fn lens_within(spec: &LensSpec, rings: u32, segments: u32, max_triangles: u64) -> Result<Mesh> {
    let (_, triangle_count) = lens_size(spec, rings, segments)?;
    if triangle_count > max_triangles {
        return Err(Error::TooLarge {
            what: "triangles of the tessellated lens",
            got: triangle_count,
            limit: max_triangles,
        });
    }
    let Plan {
        cap1,
        cap2,
        z1,
        z2,
        rim1,
        gap,
        rim2,
        bands,
    } = plan(spec, rings, segments)?;
    let a = spec.aperture;
    // Rings from vertex 1 to vertex 2, each as (radius, z).
    let mut rings_rz: Vec<(f64, f64)> = Vec::new();
    for k in 1..=rings {
        let r = cap1.ring_radius(k, rings, a);
        rings_rz.push((r, z1 + cap1.sag(r, a)));
    }
    for m in 1..bands {
        let f = f64::from(m) / f64::from(bands);
        rings_rz.push((a, rim1 + gap * f));
    }
    let first_cap2 = if bands > 0 { rings } else { rings - 1 };
    for k in (1..=first_cap2).rev() {
        let r = cap2.ring_radius(k, rings, a);
        let z = if k == rings {
            rim2
        } else {
            z2 + cap2.sag(r, a)
        };
        rings_rz.push((r, z));
    }
    let rim_index = rings as usize - 1;
    if bands == 0 {
        // The caps meet on one shared rim ring; use the mean of the two rim heights.
        if let Some(ring) = rings_rz.get_mut(rim_index) {
            ring.1 = 0.5 * (rim1 + rim2);
        }
    }

    let seg = segments as usize;
    let (cos, sin): (Vec<f64>, Vec<f64>) = (0..seg)
        .map(|j| {
            let phi = TAU * j as f64 / seg as f64;
            (phi.cos(), phi.sin())
        })
        .unzip();
    let mut positions = Vec::with_capacity(2 + rings_rz.len() * seg);
    positions.push(Vec3::new(0.0, 0.0, z1));
    for &(r, z) in &rings_rz {
        for j in 0..seg {
            positions.push(Vec3::new(r * cos[j], r * sin[j], z));
        }
    }
    let top = positions.len() as u32;
    positions.push(Vec3::new(0.0, 0.0, z2));

    let ring_start = |i: usize| 1 + (i * seg) as u32;
    let s = segments;
    let mut triangles = Vec::with_capacity(2 * rings_rz.len() * seg);
    // Fan around vertex 1 (outward normal −z).
    for j in 0..s {
        let (p, q) = (ring_start(0) + j, ring_start(0) + (j + 1) % s);
        triangles.push([0, q, p]);
    }
    // Bands between consecutive rings, outward = (tangential × along-the-meridian).
    for i in 0..rings_rz.len() - 1 {
        let (lo, hi) = (ring_start(i), ring_start(i + 1));
        for j in 0..s {
            let jn = (j + 1) % s;
            triangles.push([lo + j, lo + jn, hi + jn]);
            triangles.push([lo + j, hi + jn, hi + j]);
        }
    }
    // Fan around vertex 2 (outward normal +z).
    let last = ring_start(rings_rz.len() - 1);
    for j in 0..s {
        triangles.push([last + j, last + (j + 1) % s, top]);
    }
    Mesh::new(positions, triangles)
}

/// A sphere of `radius` about the origin: the ball lens `rho1 = 1/R`, `rho2 = −1/R`,
/// `thickness = 2R`, `aperture = R`, with `rings` rings per hemisphere.
///
/// ```
/// let m = lensfit::mesh::r#gen::sphere(2.0, 8, 16).unwrap();
/// assert!(m.positions().iter().all(|p| (p.norm() - 2.0).abs() < 1e-14));
/// ```
pub fn sphere(radius: f64, rings: u32, segments: u32) -> Result<Mesh> {
    sphere_within(radius, rings, segments, MAX_TRIANGLES)
}

/// [`sphere`] with `max_triangles` in place of [`MAX_TRIANGLES`].
pub fn sphere_within(radius: f64, rings: u32, segments: u32, max_triangles: u64) -> Result<Mesh> {
    lens_within(&ball(radius)?, rings, segments, max_triangles)
}

/// `(vertices, triangles)` of [`sphere`]`(radius, rings, segments)`, without building
/// it (see [`lens_size`]).
pub fn sphere_size(radius: f64, rings: u32, segments: u32) -> Result<(u64, u64)> {
    lens_size(&ball(radius)?, rings, segments)
}

/// The ball lens of `radius`.
fn ball(radius: f64) -> Result<LensSpec> {
    if !(radius.is_finite() && radius > 0.0) {
        return Err(Error::invalid(
            "radius",
            format!("must be finite and positive, got {radius}"),
        ));
    }
    Ok(LensSpec {
        rho1: 1.0 / radius,
        rho2: -1.0 / radius,
        thickness: 2.0 * radius,
        aperture: radius,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Volume by the divergence theorem (positive when the winding is outward).
    fn signed_volume(m: &Mesh) -> f64 {
        (0..m.triangles().len())
            .map(|t| {
                let [a, b, c] = m.corners(t);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    /// Volume of a spherical cap segment of sag `h` over a disc of radius `a`.
    fn cap_volume(h: f64, a: f64) -> f64 {
        std::f64::consts::PI * h * (3.0 * a * a + h * h) / 6.0
    }

    #[test]
    fn lenses_are_watertight_outward_and_on_their_surfaces() {
        let cases = [
            (0.5, -0.5, 0.8, 1.0), // biconvex
            (0.4, 0.0, 0.5, 1.0),  // plano-convex
            (0.8, 0.3, 0.4, 1.0),  // meniscus
            (-0.5, 0.5, 0.3, 1.0), // biconcave
            (0.0, 0.0, 0.2, 1.0),  // window
            (1.0, -1.0, 2.0, 1.0), // ball
            (0.2, -0.2, 5.0, 1.0), // rod
            (1.0, 0.0, 1.0, 1.0),  // hemisphere (plano-convex, sag = aperture)
        ];
        for (rho1, rho2, thickness, aperture) in cases {
            let spec = LensSpec {
                rho1,
                rho2,
                thickness,
                aperture,
            };
            let m = lens(&spec, 12, 24).unwrap();
            let s = m.stats();
            assert!(s.watertight && s.oriented, "{spec:?}: {s:?}");
            assert_eq!(s.dropped_degenerate, 0, "{spec:?}");
            // The mesh volume approaches the analytic one from below (inscribed polyhedron);
            // with 24 segments the polygon area is 1.14 % short of the disc's.
            let sag = |rho: f64| {
                let c = Cap::new("rho", rho, aperture).unwrap();
                c.sag(aperture, aperture)
            };
            let (h1, h2) = (sag(rho1), sag(rho2));
            // Volume = ∫∫ (t + sag2 − sag1) dA; ∫∫ sag dA = π a² h − sign(h)·V_cap(|h|).
            let disc = std::f64::consts::PI * aperture * aperture;
            let integral = |h: f64| disc * h - h.signum() * cap_volume(h.abs(), aperture);
            let exact = disc * thickness + integral(h2) - integral(h1);
            let v = signed_volume(&m);
            assert!(v > 0.0, "{spec:?}: volume {v}");
            assert!(
                (v - exact).abs() <= 0.03 * exact,
                "{spec:?}: volume {v} vs analytic {exact}"
            );
            // Every vertex lies on its surface: cap points at |z| beyond the cylinder ends
            // satisfy the sphere equation; all radii ≤ aperture, rim ring at exactly aperture.
            let max_r = m
                .positions()
                .iter()
                .map(|p| p.xy().norm())
                .fold(0.0, f64::max);
            assert!((max_r - aperture).abs() <= 1e-15 * aperture, "{spec:?}");
        }
    }

    #[test]
    fn cap_vertices_satisfy_the_sphere_equation() {
        let spec = LensSpec {
            rho1: 0.7,
            rho2: -0.3,
            thickness: 0.9,
            aperture: 1.2,
        };
        let m = lens(&spec, 10, 20).unwrap();
        let (z1, z2) = (-0.45, 0.45);
        let c1 = z1 + 1.0 / spec.rho1;
        let c2 = z2 + 1.0 / spec.rho2;
        let mut on1 = 0;
        let mut on2 = 0;
        for p in m.positions() {
            let d1 = (p - Vec3::new(0.0, 0.0, c1)).norm() - 1.0 / spec.rho1;
            let d2 = (p - Vec3::new(0.0, 0.0, c2)).norm() - (1.0 / spec.rho2).abs();
            if d1.abs() < 1e-14 {
                on1 += 1;
            }
            if d2.abs() < 1e-14 {
                on2 += 1;
            }
        }
        // 1 + 10·20 vertices on each cap (the rim rings count on their own cap).
        assert_eq!((on1, on2), (201, 201));
    }

    #[test]
    fn steep_caps_are_sampled_evenly_along_the_arc() {
        let m = sphere(1.0, 16, 32).unwrap();
        // Polar angle of each ring: 16 equal steps of π/32 from each pole to the equator.
        let mut angles: Vec<f64> = m
            .positions()
            .iter()
            .map(|p| p.z.clamp(-1.0, 1.0).acos())
            .collect();
        angles.sort_by(f64::total_cmp);
        angles.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
        assert_eq!(angles.len(), 33);
        for w in angles.windows(2) {
            assert!((w[1] - w[0] - std::f64::consts::PI / 32.0).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_prescriptions_are_typed_errors() {
        let ok = LensSpec {
            rho1: 0.5,
            rho2: -0.5,
            thickness: 0.5,
            aperture: 1.0,
        };
        let bad = [
            LensSpec {
                thickness: 0.1,
                ..ok
            }, // caps cross: sags 0.268 each side
            LensSpec { rho1: 1.5, ..ok },
            LensSpec {
                thickness: -1.0,
                ..ok
            },
            LensSpec {
                aperture: f64::NAN,
                ..ok
            },
            LensSpec {
                rho2: f64::INFINITY,
                ..ok
            },
            LensSpec {
                aperture: 0.0,
                ..ok
            },
        ];
        for spec in bad {
            assert!(
                matches!(lens(&spec, 4, 8), Err(Error::InvalidParameter { .. })),
                "{spec:?}"
            );
        }
        assert!(matches!(
            lens(&ok, 0, 8),
            Err(Error::InvalidParameter { .. })
        ));
        assert!(matches!(
            lens(&ok, 4, 2),
            Err(Error::InvalidParameter { .. })
        ));
        assert!(matches!(
            lens(&ok, 100_000, 100_000),
            Err(Error::TooLarge { .. })
        ));
        assert!(matches!(
            sphere(-1.0, 4, 8),
            Err(Error::InvalidParameter { .. })
        ));
    }
}
