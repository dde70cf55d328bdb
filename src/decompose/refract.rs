//! Refraction through several lens domains (Sec. 6, Fig. 6 of the paper): a ray
//! through a multi-domain object crosses the domains it meets, in the order it meets
//! them. A lens domain is crossed by Procedure 1
//! ([`crate::optics::mirror::procedure1`]): the exit ray of one lens is the incident
//! ray of the next, and the `M_u` mirrors about the lens planes compose along the way.
//! A shell domain is one refracting surface ([`crate::optics::trace::refract_surface`]):
//! the ray enters the glass there, or leaves it if it is already inside, so that two
//! shells of a closed solid met one after the other (its front and its back) act as
//! the thick lens they bound, the path between them in the glass.
//!
//! Owns [`DomainLenses`] (the placed domains of a [`Decomposition`]) and
//! [`MultiRefraction`] (what a ray did). The optics — exact Snell or the paraxial
//! transfer of eq. 7–8, the mirrors — are [`crate::optics`]'s; this module only decides
//! which domain comes next: of the domains not crossed yet, the one the ray meets
//! first ahead of its current point, and in which medium the ray travels.

use crate::fit::Lens;
use crate::math::{Mat3, Vec3};
use crate::optics::mirror::{PlacedLens, Procedure1, procedure1};
use crate::optics::trace::{Model, Status, SurfaceStep, TraceOptions, refract_surface};

use super::{Decomposition, DomainKind};

/// The domains of a decomposition placed in the world, ready to refract rays.
#[derive(Clone, Debug, PartialEq)]
pub struct DomainLenses {
    /// Per domain, its lens as [`crate::optics`] places it (vertex 1 as origin); a
    /// shell's surface is its surface 1.
    placed: Vec<PlacedLens>,
    /// Per domain, lens or shell.
    kinds: Vec<DomainKind>,
    /// Per domain, a sphere (centre, radius) around its caps: a ray that misses it
    /// misses the domain, without a trace.
    bounds: Vec<(Vec3, f64)>,
}

/// A sphere around the caps of `lens` (within its aperture): centred midway between the
/// vertices, its radius the aperture plus the half-thickness plus both sags (a cap
/// beyond its sphere's equator bulges by at most the sphere's radius).
fn bounds(lens: &Lens) -> (Vec3, f64) {
    let a = lens.aperture.abs();
    let sag = |rho: f64| {
        let r = 1.0 / rho.abs();
        if a < r { r - (r * r - a * a).sqrt() } else { r }
    };
    let mid = lens.center + lens.axis() * (lens.v1 + 0.5 * lens.thickness);
    let radius = a + 0.5 * lens.thickness.abs() + sag(lens.rho1) + sag(lens.rho2);
    (mid, radius * (1.0 + 1e-9))
}

/// Whether the ray from `p` along unit `d` meets the ball `(c, r)` ahead of `p` (or
/// starts in it).
fn meets(p: &Vec3, d: &Vec3, (c, r): &(Vec3, f64)) -> bool {
    let o = c - p;
    let along = o.dot(d);
    let miss2 = (o - d * along).norm_squared();
    miss2 <= r * r && (along >= 0.0 || o.norm_squared() <= r * r)
}

/// What a ray did through the domains.
#[derive(Clone, Debug, PartialEq)]
pub struct MultiRefraction {
    /// [`Status::Ok`] when the ray left every domain it met ([`Status::Miss`] is never
    /// answered: a ray that meets no domain is `Ok` with nothing crossed);
    /// [`Status::Tir`] when total internal reflection stopped it at the last domain of
    /// `crossed`.
    pub status: Status,
    /// The domains crossed, in order (for `Tir`, the last one is where it stopped).
    pub crossed: Vec<usize>,
    /// The last point where a domain acted on the ray (world); the starting point when
    /// nothing was crossed.
    pub point: Vec3,
    /// The final direction (world, unit): the refracted direction after the last
    /// domain, the reflected direction for `Tir`.
    pub direction: Vec3,
    /// `M_un ⋯ M_u1` over the domains crossed (not the one that stopped a `Tir`): the
    /// mirrors about their planes in the order applied (the identity when nothing was
    /// crossed).
    pub mirrors: Mat3,
    /// The ray ended inside the glass: it entered through a shell and met no surface
    /// to leave by (the shells it met do not close around it).
    pub inside: bool,
}

/// A lens placed for [`crate::optics::mirror`].
fn placed(lens: &Lens) -> PlacedLens {
    PlacedLens {
        rotation: lens.rotation,
        origin: lens.vertex1(),
        lens: lens.prescription(),
    }
}

/// One step: a lens by Procedure 1, or a surface.
enum Step {
    Lens(Procedure1),
    Surface(SurfaceStep),
}

impl DomainLenses {
    /// The lens or surface of every domain of `d`, indexed by domain id.
    pub fn new(d: &Decomposition) -> DomainLenses {
        let parts: Vec<(Lens, DomainKind)> = d
            .domains
            .iter()
            .map(|dom| (dom.fit.lens, dom.kind))
            .collect();
        DomainLenses::from_parts(&parts)
    }

    /// Lens domains given directly (domain `i` is `lenses[i]`).
    pub fn from_lenses(lenses: &[Lens]) -> DomainLenses {
        let parts: Vec<(Lens, DomainKind)> =
            lenses.iter().map(|l| (*l, DomainKind::Lens)).collect();
        DomainLenses::from_parts(&parts)
    }

    /// Domains given directly: a lens, or a shell whose surface is the lens's surface 1
    /// (`rho1` at vertex 1, within `aperture`).
    pub fn from_parts(parts: &[(Lens, DomainKind)]) -> DomainLenses {
        DomainLenses {
            placed: parts.iter().map(|(l, _)| placed(l)).collect(),
            kinds: parts.iter().map(|(_, k)| *k).collect(),
            bounds: parts.iter().map(|(l, _)| bounds(l)).collect(),
        }
    }

    /// The placed lens of each domain.
    pub fn placed(&self) -> &[PlacedLens] {
        &self.placed
    }

    /// The ray from `point` along unit `dir` (world), starting in air, through the
    /// domains it meets, in order, by `model` (exact Snell or the paraxial transfer)
    /// with `opts` (for the lenses' internal reflections). Each domain is crossed at
    /// most once; the ray goes on from each one until no domain left is ahead of it.
    pub fn refract(
        &self,
        point: &Vec3,
        dir: &Vec3,
        model: Model,
        opts: &TraceOptions,
    ) -> MultiRefraction {
        self.refract_from(point, dir, false, model, opts)
    }

    /// [`DomainLenses::refract`] for a ray that starts in the glass when `in_glass`
    /// (the first shell it meets takes it out).
    pub fn refract_from(
        &self,
        point: &Vec3,
        dir: &Vec3,
        in_glass: bool,
        model: Model,
        opts: &TraceOptions,
    ) -> MultiRefraction {
        let mut out = MultiRefraction {
            status: Status::Ok,
            crossed: Vec::new(),
            point: *point,
            direction: *dir,
            mirrors: Mat3::identity(),
            inside: in_glass,
        };
        let mut done = vec![false; self.placed.len()];
        for _ in 0..self.placed.len() {
            let Some((i, step)) =
                self.next(&out.point, &out.direction, &done, out.inside, model, opts)
            else {
                break;
            };
            done[i] = true;
            out.crossed.push(i);
            let p = &self.placed[i];
            let status = match step {
                Step::Lens(s) => {
                    out.point = s.exit_point;
                    out.direction = s.refracted;
                    s.status
                }
                Step::Surface(s) => {
                    out.point = p.to_world_point(&s.point);
                    out.direction = p.rotation.transpose() * s.direction;
                    if s.status == Status::Ok {
                        out.inside = !out.inside;
                    }
                    s.status
                }
            };
            if status != Status::Ok {
                out.status = status;
                break;
            }
            out.mirrors = p.mirror() * out.mirrors;
        }
        out
    }

    /// Of the domains not `done`, the one the ray from `point` along `dir` meets first
    /// (strictly ahead of `point`), with its step; `inside` says the ray travels in the
    /// glass (a surface then takes it out, a lens is crossed as in air).
    fn next(
        &self,
        point: &Vec3,
        dir: &Vec3,
        done: &[bool],
        inside: bool,
        model: Model,
        opts: &TraceOptions,
    ) -> Option<(usize, Step)> {
        // A ray leaving one domain starts on its surface: "ahead" allows for the
        // rounding of that point, relative to the scene's scale.
        let eps = 1e-9 * (1.0 + point.norm());
        let mut best: Option<(f64, usize, Step)> = None;
        for (i, p) in self.placed.iter().enumerate() {
            if done.get(i).copied().unwrap_or(true)
                || self.bounds.get(i).is_some_and(|b| !meets(point, dir, b))
            {
                continue;
            }
            let (t, step) = match self.kinds.get(i) {
                Some(DomainKind::Shell) => {
                    let (from, to) = if inside {
                        (p.lens.ior, 1.0)
                    } else {
                        (1.0, p.lens.ior)
                    };
                    let s = refract_surface(
                        p.lens.rho1,
                        p.lens.aperture,
                        from,
                        to,
                        &p.to_lens_point(point),
                        &(p.rotation * dir),
                        model,
                    );
                    if s.status == Status::Miss {
                        continue;
                    }
                    (s.distance, Step::Surface(s))
                }
                _ => {
                    let s = procedure1(p, point, dir, model, opts);
                    if s.status == Status::Miss {
                        continue;
                    }
                    let entry = p.to_world_point(&s.trace.entry_point);
                    ((entry - point).dot(dir), Step::Lens(s))
                }
            };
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
    use crate::decompose::DomainKind;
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

    /// A thick lens given as its two surfaces — two shells, front and back, as a closed
    /// solid split into lens domains has them — refracts as the lens: exact traces
    /// agree to rounding, in either direction; paraxial ones to the small-angle terms
    /// the line between the surfaces keeps and eq. 8's translation drops.
    #[test]
    fn the_two_shells_of_a_solid_act_as_its_lens() {
        let (a, b, c) = (0.3f64, -0.2f64, 0.1f64);
        let rotation = *nalgebra::Rotation3::from_euler_angles(a, b, c).matrix();
        let mut lens = lens_at(Vec3::new(0.1, -0.2, 0.3), 0.5, -0.4, 0.6, 1.0);
        lens.rotation = rotation;
        let front = Lens {
            rho2: lens.rho1,
            thickness: 0.0,
            ..lens
        };
        let back = Lens {
            rho1: lens.rho2,
            v1: lens.v2(),
            thickness: 0.0,
            ..lens
        };
        let shells =
            DomainLenses::from_parts(&[(back, DomainKind::Shell), (front, DomainKind::Shell)]);
        let solid = DomainLenses::from_lenses(&[lens]);
        let opts = TraceOptions::default();
        let axis = lens.axis();
        let (e1, e2) = (rotation.row(0).transpose(), rotation.row(1).transpose());
        let mut checked = 0;
        for (h1, h2, t1, t2) in [
            (0.0, 0.0, 0.0, 0.0),
            (0.3, -0.1, 0.02, 0.01),
            (-0.5, 0.4, -0.05, 0.03),
            (0.1, 0.6, 0.0, -0.08),
        ] {
            for sign in [1.0, -1.0] {
                let dir = (axis * sign + e1 * t1 + e2 * t2).normalize();
                let start = lens.center + e1 * h1 + e2 * h2 - dir * 4.0;
                let want = solid.refract(&start, &dir, Model::Exact, &opts);
                let got = shells.refract(&start, &dir, Model::Exact, &opts);
                assert_eq!(want.status, Status::Ok);
                assert_eq!(got.status, Status::Ok);
                assert!(!got.inside);
                let order = if sign > 0.0 { vec![1, 0] } else { vec![0, 1] };
                assert_eq!(got.crossed, order, "{h1} {h2} {sign}");
                assert!(
                    (got.direction - want.direction).norm() < 1e-12,
                    "{h1} {h2} {sign}: {} vs {}",
                    got.direction,
                    want.direction
                );
                assert!((got.point - want.point).norm() < 1e-12);
                // The converging lens bends off-axis rays.
                if h1 != 0.0 {
                    assert!((got.direction - dir).norm() > 1e-2);
                }
                let want = solid.refract(&start, &dir, Model::Paraxial, &opts);
                let got = shells.refract(&start, &dir, Model::Paraxial, &opts);
                assert_eq!(got.status, Status::Ok);
                assert!(!got.inside);
                let off = got.direction.cross(&want.direction).norm();
                assert!(off < 1e-3, "{h1} {h2} {sign}: paraxial {off}");
                checked += 1;
            }
        }
        assert_eq!(checked, 8);
        // Through the front surface alone, the ray stays in the glass.
        let one = DomainLenses::from_parts(&[(front, DomainKind::Shell)]);
        let start = lens.center - axis * 4.0 + e1 * 0.3;
        let got = one.refract(&start, &axis, Model::Exact, &opts);
        assert!(got.inside && got.crossed == vec![0]);
        // Inside, steeply at the back surface: total internal reflection stops it.
        let back_only = DomainLenses::from_parts(&[(back, DomainKind::Shell)]);
        let from = lens.center + e1 * 0.2;
        let steep = (axis * 0.5 + e1 * 0.9).normalize();
        let entering = back_only.refract(&from, &steep, Model::Exact, &opts);
        assert_eq!(entering.status, Status::Ok, "from air it enters");
        assert!(entering.inside);
        let inside = back_only.refract_from(&from, &steep, true, Model::Exact, &opts);
        assert_eq!(inside.status, Status::Tir);
    }
}
