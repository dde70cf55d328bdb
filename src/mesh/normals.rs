//! Per-corner shading normals for the renderer.
//!
//! [`NormalMode::Auto`] takes the file's normals when it has them (per vertex or per
//! corner) and otherwise computes smooth normals that do not cross creases:
//! vertices are welded by exact position (so UV seams are smoothed across), and the
//! corners around a vertex share one normal when they are joined through edges whose
//! dihedral angle is at most the crease angle. Each shared normal is the
//! corner-angle-weighted (or area-weighted) mean of its triangles' normals. Boundary edges,
//! non-manifold edges (three or more triangles) and edges between triangles wound
//! against each other are creases. [`NormalMode::Faceted`] gives every corner its
//! triangle's normal. Linear time.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::topology::{EdgeGroups, UnionFind, cross, slot, unit, weld_by_position};
use crate::mesh::{Mesh, PAR_MIN_LEN};

/// Where shading normals come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NormalMode {
    /// The file's normals when it has them, otherwise [`NormalMode::Smooth`].
    #[default]
    Auto,
    /// Computed smooth normals that do not cross creases, ignoring the file's normals.
    Smooth,
    /// Each corner gets its triangle's normal.
    Faceted,
}

/// How the triangles around a vertex weigh in its smooth normal.
///
/// On a 64 × 128 UV sphere the worst corner normal is 0.022° from radial with
/// [`NormalWeighting::Angle`] and 0.47° with [`NormalWeighting::Area`] (at the ring
/// next to each pole, where thin cap triangles meet wide band quads), hence the default.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NormalWeighting {
    /// By the triangle's angle at the corner: insensitive to how a surface is cut into triangles.
    #[default]
    Angle,
    /// By triangle area.
    Area,
}

/// Options of [`shading_normals`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalOptions {
    /// Where normals come from.
    pub mode: NormalMode,
    /// Edges whose two triangles' normals differ by more than this many degrees are
    /// creases, never smoothed across; in `[0, 180]`. Default 60.
    pub crease_angle_deg: f64,
    /// How smooth normals are weighted.
    pub weighting: NormalWeighting,
}

impl Default for NormalOptions {
    fn default() -> Self {
        NormalOptions {
            mode: NormalMode::Auto,
            crease_angle_deg: 60.0,
            weighting: NormalWeighting::Angle,
        }
    }
}

/// Unit shading normals for every triangle corner: `result[t][k]` belongs to corner
/// `k` of triangle `t`.
///
/// Errors: [`Error::InvalidParameter`] when `crease_angle_deg` is not in `[0, 180]`.
///
/// ```
/// use lensfit::mesh::{shading_normals, Mesh, NormalOptions};
/// use lensfit::math::Vec3;
/// // Two faces of a cube meeting at a right angle keep their own normals.
/// let p = Vec3::new;
/// let m = Mesh::new(
///     vec![p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0), p(1.0, 1.0, 0.0), p(0.0, 1.0, 0.0),
///          p(0.0, 0.0, 1.0), p(1.0, 0.0, 1.0)],
///     vec![[0, 2, 1], [0, 3, 2], [0, 1, 5], [0, 5, 4]],
/// ).unwrap();
/// let n = shading_normals(&m, &NormalOptions::default()).unwrap();
/// assert_eq!(n[0][0], Vec3::new(0.0, 0.0, -1.0));
/// assert_eq!(n[2][0], Vec3::new(0.0, -1.0, 0.0));
/// ```
pub fn shading_normals(mesh: &Mesh, options: &NormalOptions) -> Result<Vec<[Vec3; 3]>> {
    let crease = options.crease_angle_deg;
    if !(0.0..=180.0).contains(&crease) {
        return Err(Error::invalid(
            "crease_angle_deg",
            format!("{crease} is not in [0, 180] degrees"),
        ));
    }
    let tris = mesh.triangles();
    match options.mode {
        NormalMode::Auto if mesh.corner_normals().is_some() => {
            Ok(mesh.corner_normals().map(<[_]>::to_vec).unwrap_or_default())
        }
        NormalMode::Auto if mesh.normals().is_some() => {
            let n = mesh.normals().unwrap_or_default();
            Ok(tris
                .par_iter()
                .with_min_len(PAR_MIN_LEN)
                .map(|t| t.map(|i| n[i as usize]))
                .collect())
        }
        NormalMode::Faceted => Ok(tris
            .par_iter()
            .with_min_len(PAR_MIN_LEN)
            .map(|&t| [unit(cross(mesh, t)); 3])
            .collect()),
        NormalMode::Auto | NormalMode::Smooth => {
            Ok(smooth(mesh, crease.to_radians().cos(), options.weighting))
        }
    }
}

fn smooth(mesh: &Mesh, cos_crease: f64, weighting: NormalWeighting) -> Vec<[Vec3; 3]> {
    let tris = mesh.triangles();
    let positions = mesh.positions();
    let weld = weld_by_position(mesh);
    let edges = EdgeGroups::new(tris, &weld);
    let crosses: Vec<Vec3> = tris
        .par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|&t| cross(mesh, t))
        .collect();
    let units: Vec<Vec3> = crosses.par_iter().map(|&c| unit(c)).collect();

    // Corners 3t + k around one welded vertex are joined across smooth edges.
    let mut corners = UnionFind::new(tris.len() * 3);
    let corner_at = |t: usize, w: u32| -> u32 {
        let k = (0..3)
            .find(|&k| weld[tris[t][k] as usize] == w)
            .unwrap_or(0);
        (3 * t + k) as u32
    };
    edges.for_each(|lo, hi, group| {
        let &[s, r] = group else { return };
        let (t1, t2) = (slot(s) / 3, slot(r) / 3);
        if units[t1].dot(&units[t2]) < cos_crease {
            return;
        }
        corners.union(corner_at(t1, lo), corner_at(t2, lo));
        corners.union(corner_at(t1, hi), corner_at(t2, hi));
    });

    // Each corner's weight (the costly part, an arc cosine per corner) in parallel; the
    // sums below add them in corner order, so the result does not depend on threads.
    let weights: Vec<[Vec3; 3]> = (0..tris.len())
        .into_par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|t| match weighting {
            NormalWeighting::Area => [crosses[t]; 3],
            NormalWeighting::Angle => {
                let tri = tris[t];
                [0, 1, 2].map(|k| {
                    let p = |j: usize| positions[tri[(k + j) % 3] as usize];
                    let (e1, e2) = (p(1) - p(0), p(2) - p(0));
                    units[t] * e1.angle(&e2)
                })
            }
        })
        .collect();
    let mut sums = vec![Vec3::zeros(); tris.len() * 3];
    let mut roots = vec![0u32; tris.len() * 3];
    for (c, root) in roots.iter_mut().enumerate() {
        *root = corners.find(c as u32);
        sums[*root as usize] += weights[c / 3][c % 3];
    }
    let sums: Vec<Vec3> = sums.into_par_iter().map(unit).collect();
    (0..tris.len())
        .into_par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|t| {
            let n = |k: usize| {
                let s = sums[roots[3 * t + k] as usize];
                // A group whose weights cancel (a needle fan) falls back to the face normal.
                if s == Vec3::zeros() { units[t] } else { s }
            };
            [n(0), n(1), n(2)]
        })
        .collect()
}
