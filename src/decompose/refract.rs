//! Refraction through several lens domains (Sec. 6, Fig. 6 of the paper): a ray
//! through a multi-domain object crosses the domains' lenses it meets, in the order it
//! meets them, each by Procedure 1 ([`crate::optics::mirror::procedure1`]): the exit
//! ray of one lens is the incident ray of the next, and the `M_u` mirrors about the
//! lens planes compose along the way.
//!
//! Owns [`DomainLenses`] (the placed lenses of a [`Decomposition`]) and
//! [`MultiRefraction`] (what a ray did). The optics — exact Snell or the paraxial
//! transfer of eq. 8, the mirrors — are [`crate::optics`]'s; this module only decides
//! which lens comes next: of the lenses not crossed yet, the one whose surface the ray
//! enters first ahead of its current point.

use crate::fit::Lens;
use crate::math::{Mat3, Vec3};
use crate::optics::mirror::{PlacedLens, Procedure1, procedure1};
use crate::optics::trace::{Model, Status, TraceOptions};

use super::Decomposition;

/// The lenses of a decomposition placed in the world, ready to refract rays.
#[derive(Clone, Debug, PartialEq)]
pub struct DomainLenses {
    /// Per domain, its lens as [`crate::optics`] places it (vertex 1 as origin).
    placed: Vec<PlacedLens>,
}

/// What a ray did through the domains.
#[derive(Clone, Debug, PartialEq)]
pub struct MultiRefraction {
    /// [`Status::Ok`] when the ray left every lens it met ([`Status::Miss`] is never
    /// answered: a ray that meets no lens is `Ok` with nothing crossed); [`Status::Tir`]
    /// when total internal reflection stopped it inside the last domain of `crossed`.
    pub status: Status,
    /// The domains crossed, in order (for `Tir`, the last one is where it stopped).
    pub crossed: Vec<usize>,
    /// The last exit point (world); the starting point when nothing was crossed.
    pub point: Vec3,
    /// The final direction (world, unit): the refracted direction after the last lens
    /// left, the reflected direction inside the glass for `Tir`.
    pub direction: Vec3,
    /// `M_un ⋯ M_u1` over the lenses left: the mirrors about their planes in the order
    /// applied (the identity when nothing was crossed).
    pub mirrors: Mat3,
}

/// A lens placed for [`crate::optics::mirror`].
fn placed(lens: &Lens) -> PlacedLens {
    PlacedLens {
        rotation: lens.rotation,
        origin: lens.vertex1(),
        lens: lens.prescription(),
    }
}

impl DomainLenses {
    /// The lenses of every domain of `d`, indexed by domain id.
    pub fn new(d: &Decomposition) -> DomainLenses {
        DomainLenses {
            placed: d.domains.iter().map(|dom| placed(&dom.fit.lens)).collect(),
        }
    }

    /// Lenses given directly (domain `i` is `lenses[i]`).
    pub fn from_lenses(lenses: &[Lens]) -> DomainLenses {
        DomainLenses {
            placed: lenses.iter().map(placed).collect(),
        }
    }

    /// The placed lens of each domain.
    pub fn placed(&self) -> &[PlacedLens] {
        &self.placed
    }

    /// The ray from `point` along unit `dir` (world) through the lenses it meets, in
    /// order, by `model` (exact Snell or the paraxial transfer) with `opts`. Each lens
    /// is crossed at most once; the ray goes on from each exit point until no lens
    /// left is ahead of it.
    pub fn refract(
        &self,
        point: &Vec3,
        dir: &Vec3,
        model: Model,
        opts: &TraceOptions,
    ) -> MultiRefraction {
        let mut out = MultiRefraction {
            status: Status::Ok,
            crossed: Vec::new(),
            point: *point,
            direction: *dir,
            mirrors: Mat3::identity(),
        };
        let mut done = vec![false; self.placed.len()];
        for _ in 0..self.placed.len() {
            let Some((i, step)) = self.next(&out.point, &out.direction, &done, model, opts) else {
                break;
            };
            done[i] = true;
            out.crossed.push(i);
            out.point = step.exit_point;
            out.direction = step.refracted;
            if step.status != Status::Ok {
                out.status = step.status;
                break;
            }
            out.mirrors = self.placed[i].mirror() * out.mirrors;
        }
        out
    }

    /// Of the lenses not `done`, the one the ray from `point` along `dir` enters first
    /// (strictly ahead of `point`), with its Procedure 1 step.
    fn next(
        &self,
        point: &Vec3,
        dir: &Vec3,
        done: &[bool],
        model: Model,
        opts: &TraceOptions,
    ) -> Option<(usize, Procedure1)> {
        // A ray leaving one lens starts on its surface: "ahead" allows for the
        // rounding of that exit point, relative to the scene's scale.
        let eps = 1e-9 * (1.0 + point.norm());
        let mut best: Option<(f64, usize, Procedure1)> = None;
        for (i, p) in self.placed.iter().enumerate() {
            if done.get(i).copied().unwrap_or(true) {
                continue;
            }
            let step = procedure1(p, point, dir, model, opts);
            if step.status == Status::Miss {
                continue;
            }
            let entry = p.to_world_point(&step.trace.entry_point);
            let t = (entry - point).dot(dir);
            if t > eps && best.as_ref().is_none_or(|(b, _, _)| t < *b) {
                best = Some((t, i, step));
            }
        }
        best.map(|(_, i, s)| (i, s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optics::mirror::procedure1_chain;

    fn lens_at(center: Vec3, rho1: f64, rho2: f64, thickness: f64, aperture: f64) -> Lens {
        Lens {
            center,
            rotation: Mat3::identity(),
            rho1,
            rho2,
            v1: -0.5 * thickness,
            thickness,
            aperture,
            ior: 1.5,
        }
    }

    /// Two lenses one behind the other on the z axis, given in the wrong order: the
    /// ray crosses them front to back, and the result is optics' own chain in that
    /// order (exact and paraxial alike).
    #[test]
    fn lenses_are_crossed_in_the_order_met() {
        let front = lens_at(Vec3::new(0.0, 0.0, 0.0), 0.5, -0.5, 0.4, 1.0);
        let back = lens_at(Vec3::new(0.0, 0.0, 2.0), 0.3, -0.2, 0.3, 1.0);
        let lenses = DomainLenses::from_lenses(&[back, front]);
        let start = Vec3::new(0.2, -0.1, -3.0);
        let dir = Vec3::new(0.02, 0.01, 1.0).normalize();
        let opts = TraceOptions::default();
        for model in [Model::Exact, Model::Paraxial] {
            let got = lenses.refract(&start, &dir, model, &opts);
            assert_eq!(got.crossed, vec![1, 0], "{model:?}");
            assert_eq!(got.status, Status::Ok);
            let want =
                procedure1_chain(&[placed(&front), placed(&back)], &start, &dir, model, &opts);
            assert_eq!(want.status, Status::Ok);
            assert!((got.direction - want.direction).norm() < 1e-15, "{model:?}");
            assert!((got.point - want.point).norm() < 1e-15, "{model:?}");
            assert!((got.mirrors - want.mirrors).norm() < 1e-15, "{model:?}");
            // Each lens bends the ray: the result differs from either alone.
            let one = lenses.placed()[1];
            let alone = procedure1(&one, &start, &dir, model, &opts);
            assert!((alone.refracted - got.direction).norm() > 1e-3, "{model:?}");
        }
        // Travelling the other way, the order reverses.
        let back_dir = -dir;
        let from = Vec3::new(0.2, -0.1, 5.0);
        let got = lenses.refract(&from, &back_dir, Model::Exact, &opts);
        assert_eq!(got.crossed, vec![0, 1]);
        assert_eq!(got.status, Status::Ok);
    }

    /// A ray that meets no lens goes on unchanged; one that meets only one crosses
    /// only that one.
    #[test]
    fn only_the_lenses_met_are_crossed() {
        let a = lens_at(Vec3::new(-2.0, 0.0, 0.0), 0.5, -0.5, 0.4, 0.8);
        let b = lens_at(Vec3::new(2.0, 0.0, 0.0), 0.5, -0.5, 0.4, 0.8);
        let lenses = DomainLenses::from_lenses(&[a, b]);
        let opts = TraceOptions::default();
        let none = lenses.refract(&Vec3::new(0.0, 0.0, -3.0), &Vec3::z(), Model::Exact, &opts);
        assert!(none.crossed.is_empty() && none.status == Status::Ok);
        assert_eq!(none.direction, Vec3::z());
        assert_eq!(none.mirrors, Mat3::identity());
        let start = Vec3::new(2.3, 0.0, -3.0);
        let one = lenses.refract(&start, &Vec3::z(), Model::Exact, &opts);
        assert_eq!(one.crossed, vec![1]);
        let want = procedure1(&placed(&b), &start, &Vec3::z(), Model::Exact, &opts);
        assert!((one.direction - want.refracted).norm() < 1e-15);
        // Off axis, the converging lens bends the ray towards its axis.
        assert!(one.direction.x < -1e-3);
    }
}
