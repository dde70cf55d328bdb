//! Shading: Phong for opaque surfaces, and the paper's eq. 9 for glass.
//!
//! Owns: [`Lighting`] (directional lights and ambient, `f32`), [`phong`], the glass
//! combination [`glass`] and the Kay–Greenberg transparency [`kay_greenberg`].
//!
//! Eq. 9 reads `rc = dc·D + sc·S`: the refracted colour of a pixel is the light refracted
//! through the object — looked up in the environment along the model's exit direction —
//! combined with the Phong diffuse (`D`, ambient included) and specular (`S`) terms of its
//! surface. Here the refracted light `T = tint · E(s')` enters with weight 1 (with
//! Fresnel: `(1 − F)²`, the transmittance of the entry and exit interfaces with the exit
//! taken at the entry angle — exact for a ball, close for a thin lens — plus `F · E(r)`
//! for the mirror direction `r`; light reflected inside the glass is dropped), `dc` is the material's
//! `diffuse` and the specular term is weighted by its `specular`. The material defaults
//! (`diffuse = specular = 0`) leave pure refraction, which is what the reference renders
//! show.

use glam::Vec3 as V3;

use crate::render::scene::{Glass, KayGreenberg, Light, Opaque};

/// Directional lights and ambient light, linear RGB.
#[derive(Clone, Debug, PartialEq)]
pub struct Lighting {
    /// `(unit direction toward the light, intensity)`.
    pub lights: Vec<(V3, V3)>,
    /// Ambient intensity.
    pub ambient: V3,
}

impl Lighting {
    /// From a scene's lights.
    pub fn new(lights: &[Light], ambient: [f64; 3]) -> Lighting {
        Lighting {
            lights: lights
                .iter()
                .map(|l| {
                    (
                        V3::new(
                            l.direction.x as f32,
                            l.direction.y as f32,
                            l.direction.z as f32,
                        ),
                        rgb(l.color),
                    )
                })
                .collect(),
            ambient: rgb(ambient),
        }
    }

    /// Phong diffuse (`ambient + Σ max(0, n·l) L`) and specular (`Σ max(0, r·v)^p L`,
    /// `r` the light mirrored about `n`) irradiance at unit normal `n` seen from unit
    /// direction `v` (toward the eye). `n` is turned toward the eye first (two-sided).
    pub fn terms(&self, n: V3, v: V3, shininess: f32) -> (V3, V3) {
        let n = if n.dot(v) < 0.0 { -n } else { n };
        let mut diffuse = self.ambient;
        let mut specular = V3::ZERO;
        for &(l, c) in &self.lights {
            let nl = n.dot(l);
            if nl <= 0.0 {
                continue;
            }
            diffuse += c * nl;
            let r = n * (2.0 * nl) - l;
            let rv = r.dot(v);
            if rv > 0.0 {
                specular += c * rv.powf(shininess);
            }
        }
        (diffuse, specular)
    }
}

/// Linear RGB from `f64` components.
pub fn rgb(c: [f64; 3]) -> V3 {
    V3::new(c[0] as f32, c[1] as f32, c[2] as f32)
}

/// An opaque surface: `albedo · D + ks · S`.
pub fn phong(m: &Opaque, lighting: &Lighting, n: V3, v: V3) -> V3 {
    let (d, s) = lighting.terms(n, v, m.shininess as f32);
    rgb(m.color) * d + s * m.specular as f32
}

/// Eq. 9 for glass: the refracted light `transmitted` (already `tint · E(s')`) through
/// two interfaces of Fresnel reflectance `fresnel` each, the reflected light
/// `reflected = E(r)` with weight `fresnel` (0 without Fresnel), and the surface's Phong
/// terms.
pub fn glass(
    g: &Glass,
    lighting: &Lighting,
    n: V3,
    v: V3,
    transmitted: V3,
    reflected: V3,
    fresnel: f32,
) -> V3 {
    let t = 1.0 - fresnel;
    transmitted * (t * t) + reflected * fresnel + glass_surface(g, lighting, n, v)
}

/// The glass surface's own Phong colour `dc·D + ks·S` (what Kay–Greenberg blends with
/// the background).
pub fn glass_surface(g: &Glass, lighting: &Lighting, n: V3, v: V3) -> V3 {
    // Clear glass (the default) has neither term: no lighting to evaluate per sample.
    if g.diffuse == 0.0 && g.specular == 0.0 {
        return V3::ZERO;
    }
    let (d, s) = lighting.terms(n, v, g.shininess as f32);
    rgb(g.color) * d * g.diffuse as f32 + s * g.specular as f32
}

/// Kay–Greenberg transparency `k = kmin + (kmax − kmin)(1 − (1 − z_n)^m)`, with `z_n` the
/// normal's component toward the eye, in `[0, 1]`.
///
/// ```
/// use lensfit::render::scene::KayGreenberg;
/// use lensfit::render::shade::kay_greenberg;
/// let k = KayGreenberg { kmin: 0.2, kmax: 0.9, m: 2.0 };
/// assert!((kay_greenberg(&k, 1.0) - 0.9).abs() < 1e-6);
/// assert!((kay_greenberg(&k, 0.0) - 0.2).abs() < 1e-6);
/// ```
pub fn kay_greenberg(k: &KayGreenberg, z_n: f32) -> f32 {
    let z = z_n.clamp(0.0, 1.0);
    let (kmin, kmax) = (k.kmin as f32, k.kmax as f32);
    let (x, m) = (1.0 - z, k.m as f32);
    // Whole exponents (the default is 2) by multiplication: `powf` is most of this
    // function's cost per sample, and the two agree to a few ulps.
    let xm = if m.fract() == 0.0 && (1.0..=16.0).contains(&m) {
        x.powi(m as i32)
    } else {
        x.powf(m)
    };
    kmin + (kmax - kmin) * (1.0 - xm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Vec3;

    fn lighting() -> Lighting {
        Lighting::new(
            &[Light {
                direction: Vec3::new(0.0, 0.0, 1.0),
                color: [1.0, 1.0, 1.0],
            }],
            [0.1, 0.1, 0.1],
        )
    }

    #[test]
    fn phong_terms() {
        let l = lighting();
        let m = Opaque {
            color: [0.5, 0.25, 1.0],
            specular: 0.5,
            shininess: 10.0,
        };
        // Facing the light and the eye: diffuse 1 + ambient, specular 1.
        let c = phong(&m, &l, V3::Z, V3::Z);
        assert!((c - V3::new(0.5 * 1.1 + 0.5, 0.25 * 1.1 + 0.5, 1.1 + 0.5)).length() < 1e-6);
        // Two-sided: a normal facing away is turned toward the eye.
        assert_eq!(phong(&m, &l, -V3::Z, V3::Z), c);
        // Lit at 60°: cos = 0.5 diffuse; the mirror direction is 120° from the eye's...
        let n = V3::new(3f32.sqrt() / 2.0, 0.0, 0.5);
        let (d, s) = l.terms(n, n, 10.0);
        assert!((d.x - 0.6).abs() < 1e-6);
        // r = 2(n·l)n − l; r·v with v = n equals n·l = 0.5.
        assert!((s.x - 0.5f32.powf(10.0)).abs() < 1e-7);
        // Light behind the surface: ambient only.
        let (d, s) = l.terms(V3::X, V3::X, 10.0);
        assert_eq!((d, s), (V3::splat(0.1), V3::ZERO));
    }

    #[test]
    fn glass_defaults_are_pure_refraction() {
        let g = Glass::clear(1.5);
        let l = lighting();
        let t = V3::new(0.2, 0.4, 0.6);
        let r = V3::new(1.0, 0.0, 0.0);
        assert_eq!(glass(&g, &l, V3::Z, V3::Z, t, r, 0.0), t);
        let f = glass(&g, &l, V3::Z, V3::Z, t, r, 0.25);
        assert!((f - (t * 0.5625 + r * 0.25)).length() < 1e-7);
        let shiny = Glass {
            specular: 1.0,
            diffuse: 0.5,
            ..g
        };
        let c = glass(&shiny, &l, V3::Z, V3::Z, t, r, 0.0);
        assert!((c - (t + V3::splat(1.1 * 0.5) + V3::ONE)).length() < 1e-6);
        assert_eq!(glass_surface(&g, &l, V3::Z, V3::Z), V3::ZERO);
    }

    #[test]
    fn kay_greenberg_shape() {
        let k = KayGreenberg {
            kmin: 0.1,
            kmax: 0.9,
            m: 3.0,
        };
        let mut last = kay_greenberg(&k, 0.0);
        for i in 1..=10 {
            let v = kay_greenberg(&k, i as f32 / 10.0);
            assert!(v >= last);
            last = v;
        }
        assert!((kay_greenberg(&k, 0.5) - (0.1 + 0.8 * (1.0 - 0.125))).abs() < 1e-6);
    }

    /// Whole exponents take the multiplication path, others `powf`: both match the
    /// formula evaluated in f64 to 1e-6 (f32 rounding), over the whole range of `z_n`.
    #[test]
    fn kay_greenberg_matches_the_formula_for_any_exponent() {
        for m in [1.0, 2.0, 3.0, 16.0, 17.0, 2.5, 0.7] {
            let k = KayGreenberg {
                kmin: 0.2,
                kmax: 0.9,
                m,
            };
            for i in 0..=100 {
                let z = f64::from(i) / 100.0;
                let want = 0.2 + 0.7 * (1.0 - (1.0 - z).powf(m));
                let got = f64::from(kay_greenberg(&k, z as f32));
                assert!((got - want).abs() < 1e-6, "m {m}, z {z}: {got} vs {want}");
            }
        }
    }
}
