//! The preview of a mesh's lens domains (`lensfit fit --preview`): the mesh drawn by the
//! rasterizer with each domain in its own colour, shaded by its facets' angle to the
//! eye, and each domain's optical axis drawn through its lens centre (a dark line from
//! behind surface 1 to past surface 2, a dot at the centre and one at the far end, the
//! direction light travels) — a picture a user can check at a glance.
//!
//! Owns the preview's camera (a fixed three-quarter view fitting the mesh's bounding
//! sphere), palette and axis drawing; the triangles go through [`super::raster`].

use glam::Vec3 as V3;

use crate::decompose::Decomposition;
use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::{Mesh, triangle_normals};
use crate::render::Frame;
use crate::render::camera::{Camera, sample_offsets};
use crate::render::raster::{Geometry, RasterOptions, rasterize};

/// The largest preview edge, pixels.
pub const MAX_PREVIEW_SIZE: u32 = 8192;

/// The preview's size, width × height, when none is asked for (`lensfit fit --preview`,
/// `POST /v1/lenses?output=preview`).
pub const DEFAULT_PREVIEW_SIZE: (u32, u32) = (768, 576);

/// The colour of domain `id` (linear RGB): hues spread by the golden angle, so that
/// neighbouring ids differ clearly, at two alternating lightnesses.
pub fn domain_color(id: u32) -> [f32; 3] {
    let h = (f64::from(id) * 0.618_033_988_749_895).fract() * 6.0;
    let (s, v) = if id % 2 == 0 {
        (0.65, 0.9)
    } else {
        (0.8, 0.65)
    };
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    // `h` lies in [0, 6): its sextant picks the order of the channels.
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    // sRGB-ish values to linear (the frame encodes back with the sRGB curve).
    [r + m, g + m, b + m].map(|u| (u as f32).powf(2.2))
}

/// The preview camera: looking at the centre of `lo..hi` from a three-quarter view
/// above, far enough for the bounding sphere to fill the frame.
fn preview_camera(lo: &Vec3, hi: &Vec3, width: u32, height: u32) -> Camera {
    let centre = (lo + hi) * 0.5;
    let radius = ((hi - lo).norm() * 0.5).max(1e-9 * (1.0 + centre.norm()));
    let view = Vec3::new(0.55, 0.45, 1.0).normalize();
    let tan_half_y: f64 = (15.0f64).to_radians().tan();
    let aspect = f64::from(width) / f64::from(height);
    let tan_half_x = tan_half_y * aspect;
    // The sphere fits both half-angles.
    let tan_min = tan_half_y.min(tan_half_x);
    let distance = 1.05 * radius * (1.0 + tan_min * tan_min).sqrt() / tan_min;
    let forward = -view;
    let right = forward.cross(&Vec3::y()).normalize();
    let up = right.cross(&forward);
    Camera::from_basis(
        centre + view * distance,
        forward,
        right,
        up,
        tan_half_x,
        tan_half_y,
        width,
        height,
    )
}

/// Paints a disc of radius `r` pixels at `(x, y)`.
fn disc(out: &mut [[f32; 3]], w: u32, h: u32, x: f64, y: f64, r: f64, color: [f32; 3]) {
    let (x0, x1) = (
        (x - r).floor().max(0.0),
        (x + r).ceil().min(f64::from(w) - 1.0),
    );
    let (y0, y1) = (
        (y - r).floor().max(0.0),
        (y + r).ceil().min(f64::from(h) - 1.0),
    );
    if x0 > x1 || y0 > y1 || x0.is_nan() || y0.is_nan() {
        return;
    }
    for py in y0 as u32..=y1 as u32 {
        for px in x0 as u32..=x1 as u32 {
            let (dx, dy) = (f64::from(px) + 0.5 - x, f64::from(py) + 0.5 - y);
            if dx * dx + dy * dy <= r * r {
                if let Some(p) = out.get_mut(py as usize * w as usize + px as usize) {
                    *p = color;
                }
            }
        }
    }
}

/// Draws the segment `a..b` (pixels) `r` pixels wide.
#[allow(clippy::too_many_arguments)]
fn segment(
    out: &mut [[f32; 3]],
    w: u32,
    h: u32,
    a: (f64, f64),
    b: (f64, f64),
    r: f64,
    c: [f32; 3],
) {
    let len = (b.0 - a.0).hypot(b.1 - a.1);
    // Pixels off the frame are clipped by `disc`; a very long segment (an axis seen
    // end-on from near its vanishing point) is cut to a sane number of steps.
    let steps = (2.0 * len).ceil().clamp(1.0, 8.0 * f64::from(w.max(h)));
    for k in 0..=steps as u32 {
        let t = f64::from(k) / steps;
        disc(
            out,
            w,
            h,
            a.0 + t * (b.0 - a.0),
            a.1 + t * (b.1 - a.1),
            r,
            c,
        );
    }
}

/// The domains of `d` over `mesh`, drawn `width × height` with their axes (see the
/// module docs). The PNG is [`Frame::png`] of the result.
///
/// Errors: a size of 0 or above [`MAX_PREVIEW_SIZE`]; a decomposition whose assignment
/// does not cover the mesh's triangles.
pub fn domain_preview(mesh: &Mesh, d: &Decomposition, width: u32, height: u32) -> Result<Frame> {
    for (name, v) in [("preview width", width), ("preview height", height)] {
        if v == 0 || v > MAX_PREVIEW_SIZE {
            return Err(Error::invalid(
                name,
                format!("must be 1..={MAX_PREVIEW_SIZE} pixels, got {v}"),
            ));
        }
    }
    let tris = mesh.triangles();
    if d.assignment.len() != tris.len() {
        return Err(Error::invalid(
            "assignment",
            format!(
                "{} domain ids for {} triangles",
                d.assignment.len(),
                tris.len()
            ),
        ));
    }
    let p = mesh.positions();
    let (mut lo, mut hi) = (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
    for v in tris.iter().flatten().filter_map(|&i| p.get(i as usize)) {
        lo = lo.inf(v);
        hi = hi.sup(v);
    }
    if lo.x > hi.x || lo.x.is_nan() {
        lo = Vec3::zeros();
        hi = Vec3::zeros();
    }
    let camera = preview_camera(&lo, &hi, width, height);
    let normals: Vec<[Vec3; 3]> = triangle_normals(mesh).iter().map(|n| [*n; 3]).collect();
    let mut geometry = Geometry::new();
    geometry.add(p, tris, &normals, 0, &d.assignment)?;
    let offsets = sample_offsets(4);
    let weight = 1.0 / offsets.len() as f32;
    let eye = V3::new(
        -camera.forward.x as f32,
        -camera.forward.y as f32,
        -camera.forward.z as f32,
    );
    let background = [0.9f32; 3];
    let mut color = vec![[0.0f32; 3]; width as usize * height as usize];
    rasterize(
        &geometry,
        &camera,
        &offsets,
        &RasterOptions::default(),
        &mut color,
        |px, _, frag| {
            let c = match frag {
                Some(f) => {
                    let shade = 0.3 + 0.7 * geometry.face_normal(f).dot(eye).abs();
                    domain_color(f.domain).map(|u| u * shade)
                }
                None => background,
            };
            for k in 0..3 {
                px[k] += weight * c[k];
            }
        },
    )?;
    let size = (hi - lo).norm();
    for dom in &d.domains {
        let lens = &dom.fit.lens;
        let axis = lens.axis();
        let reach = (0.25 * lens.thickness.abs() + 0.5 * lens.aperture).max(0.08 * size);
        let ends = [
            lens.center + axis * (lens.v1.min(0.0) - reach),
            lens.center,
            lens.center + axis * (lens.v2().max(0.0) + reach),
        ];
        let screen: Vec<Option<(f64, f64)>> = ends
            .iter()
            .map(|e| {
                let c = camera.to_camera(e);
                (c.z > 1e-9 && c.x.is_finite() && c.y.is_finite()).then(|| camera.project(&c))
            })
            .collect();
        let id = u32::try_from(dom.id).unwrap_or(u32::MAX);
        let dark = domain_color(id).map(|u| u * 0.25);
        let r = (f64::from(width.min(height)) / 256.0).max(1.0);
        if let (Some(a), Some(b)) = (screen[0], screen[2]) {
            segment(&mut color, width, height, a, b, r, dark);
            disc(&mut color, width, height, b.0, b.1, 2.5 * r, dark);
        }
        if let Some(c) = screen[1] {
            disc(&mut color, width, height, c.0, c.1, 2.5 * r, [0.0; 3]);
            disc(
                &mut color,
                width,
                height,
                c.0,
                c.1,
                1.5 * r,
                domain_color(id),
            );
        }
    }
    Ok(Frame {
        width,
        height,
        color,
        directions: None,
        samples: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decompose::{Budget, decompose};
    use crate::math::Mat3;
    use crate::mesh::r#gen::{self, LensSpec};

    /// Two separate lenses: both domains' colours appear, the background shows, and
    /// each axis is drawn in its domain's dark colour.
    #[test]
    fn both_domains_and_their_axes_are_drawn() {
        let spec = LensSpec {
            rho1: 0.5,
            rho2: -0.25,
            thickness: 0.6,
            aperture: 1.0,
        };
        let a = r#gen::lens(&spec, 12, 24).unwrap();
        let b = a
            .transformed(&Mat3::identity(), &Vec3::new(3.0, 0.0, 0.0), 1.0)
            .unwrap();
        let mesh = Mesh::merge(&[a, b]).unwrap();
        let d = decompose(&mesh, &Budget::default()).unwrap();
        assert_eq!(d.domains.len(), 2);
        let frame = domain_preview(&mesh, &d, 160, 120).unwrap();
        assert_eq!(frame.color.len(), 160 * 120);
        let hue = |c: &[f32; 3]| {
            let m = c.iter().copied().fold(f32::MIN, f32::max);
            c.map(|u| u / m.max(1e-6))
        };
        for id in 0..2u32 {
            let want = hue(&domain_color(id));
            let hits = frame
                .color
                .iter()
                .filter(|c| {
                    let h = hue(c);
                    (0..3).all(|k| (h[k] - want[k]).abs() < 0.05) && c[0].max(c[1]).max(c[2]) > 0.02
                })
                .count();
            assert!(hits > 200, "domain {id}: {hits} pixels of its colour");
            let dark = domain_color(id).map(|u| u * 0.25);
            assert!(frame.color.contains(&dark), "domain {id}: no axis drawn");
        }
        assert!(frame.color.contains(&[0.9; 3]));
        assert!(frame.png().unwrap().starts_with(b"\x89PNG"));
        let bad = domain_preview(&mesh, &d, 0, 10).unwrap_err();
        assert!(bad.to_string().contains("width"), "{bad}");
    }
}
