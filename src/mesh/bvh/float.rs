//! Floating-point error bounds for ray spawning (pbrt's `gamma`, `OffsetRayOrigin`,
//! `DifferenceOfProducts`; its `NextFloatUp` is `f64::next_up`), in `f64`.
//!
//! A secondary ray leaves from a point pushed off the surface along the geometric
//! normal by the error bound of the hit point, then rounded one more ulp away, so
//! it starts on the intended side at any scene scale — no fixed epsilon.

use crate::math::Vec3;

/// Unit roundoff of `f64` (half an ulp of 1).
const MACHINE_EPSILON: f64 = f64::EPSILON * 0.5;

/// `γ(n) = nε / (1 − nε)`: the bound on the relative error of `n` rounded operations.
pub(crate) fn gamma(n: u32) -> f64 {
    let ne = f64::from(n) * MACHINE_EPSILON;
    ne / (1.0 - ne)
}

/// `a·b − c·d` with one rounding error (Kahan's algorithm with FMA).
pub(crate) fn difference_of_products(a: f64, b: f64, c: f64, d: f64) -> f64 {
    let cd = c * d;
    let err = (-c).mul_add(d, cd);
    let dop = a.mul_add(b, -cd);
    dop + err
}

/// The origin for a ray leaving `p` (with per-component absolute error bound `p_err`)
/// in direction `w`: `p` moved along the geometric normal `n` by `|n|·p_err` to the side
/// `w` points into, each moved component rounded one further ulp away from `p`.
pub(crate) fn offset_ray_origin(p: &Vec3, p_err: &Vec3, n: &Vec3, w: &Vec3) -> Vec3 {
    let d = n.abs().dot(p_err);
    let mut offset = n * d;
    if w.dot(n) < 0.0 {
        offset = -offset;
    }
    let mut po = p + offset;
    for i in 0..3 {
        if offset[i] > 0.0 {
            po[i] = po[i].next_up();
        } else if offset[i] < 0.0 {
            po[i] = po[i].next_down();
        }
    }
    po
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn difference_of_products_is_exact_where_naive_cancels() {
        // a·b and c·d agree in their leading 53 bits; the naive difference is 0.
        let a = 1.0 + f64::EPSILON;
        let b = 1.0 - f64::EPSILON;
        // a·b = 1 − ε², exactly; with c = d = 1 the answer is −ε².
        let naive = a * b - 1.0;
        assert_eq!(naive, 0.0);
        assert_eq!(
            difference_of_products(a, b, 1.0, 1.0),
            -f64::EPSILON * f64::EPSILON
        );
    }

    #[test]
    fn offset_moves_to_the_side_of_w() {
        let p = Vec3::new(1.0e5, -2.0e-5, 3.0);
        let err = Vec3::new(1e-10, 1e-20, 1e-15);
        let n = Vec3::new(1.0, 0.0, 0.0);
        let out = offset_ray_origin(&p, &err, &n, &Vec3::new(0.5, 1.0, 0.0));
        let inn = offset_ray_origin(&p, &err, &n, &Vec3::new(-0.5, 1.0, 0.0));
        assert!(out.x > p.x + 1e-10 * 0.99 && inn.x < p.x - 1e-10 * 0.99);
        assert_eq!((out.y, out.z), (p.y, p.z));
        assert!(gamma(3) > 3.0 * MACHINE_EPSILON && gamma(3) < 3.0001 * MACHINE_EPSILON);
    }
}
