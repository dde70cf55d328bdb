//! Decoding environment-map images from bytes: PNG, JPEG (sRGB, decoded with the exact
//! curve), Radiance HDR and OpenEXR (linear: real light probes), the format sniffed from
//! the bytes.

use std::io::Cursor;

use image::{ColorType, DynamicImage, ImageFormat, ImageReader};

use super::color::{srgb_to_linear, srgb8_to_linear};
use super::{CubeMap, Equirect, Face, FaceImage, Limits, LinearImage};
use crate::error::{Error, Result};

/// Decodes one image to linear RGB, refusing anything wider than `max_width` or taller than
/// `max_height` before decoding it. `what` names the image in errors (`face px`, …).
///
/// 8- and 16-bit images (PNG, JPEG) are taken as sRGB and decoded with the exact curve;
/// float images (Radiance HDR, OpenEXR in half or full float) are kept linear. Alpha is
/// dropped; grey is replicated.
/// Non-finite or negative texels become 0 (see [`LinearImage`]).
///
/// Errors: [`Error::UnsupportedFormat`] when the bytes are not PNG, JPEG, Radiance HDR or
/// OpenEXR, [`Error::Image`] when decoding fails or the image has zero size,
/// [`Error::TooLarge`] above the limits.
pub fn decode_image(
    bytes: &[u8],
    what: &str,
    max_width: u32,
    max_height: u32,
) -> Result<LinearImage> {
    let image_err = |message: String| Error::Image {
        what: what.to_string(),
        message,
    };
    let patched = radiance_patched(bytes);
    let bytes = patched.as_deref().unwrap_or(bytes);
    let (w, h) = image_size(bytes, what)?;
    if w > max_width {
        return Err(Error::TooLarge {
            what: "image width",
            got: u64::from(w),
            limit: u64::from(max_width),
        });
    }
    if h > max_height {
        return Err(Error::TooLarge {
            what: "image height",
            got: u64::from(h),
            limit: u64::from(max_height),
        });
    }
    let mut r = reader(bytes, what)?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(max_width);
    limits.max_image_height = Some(max_height);
    // Room for the widest decoded layout (RGBA f32) plus decoder scratch.
    limits.max_alloc = Some(u64::from(w) * u64::from(h) * 16 + (64 << 20));
    r.limits(limits);
    let img = r.decode().map_err(|e| image_err(e.to_string()))?;
    to_linear(img, what)
}

/// The width and height an image's header declares (PNG, JPEG, Radiance HDR or
/// OpenEXR, sniffed from the bytes), read without decoding the pixels: what a caller
/// checks against its limits before anything is allocated for them. `what` names the
/// image in errors.
///
/// Errors: as [`decode_image`], but for the limits.
pub fn image_size(bytes: &[u8], what: &str) -> Result<(u32, u32)> {
    let patched = radiance_patched(bytes);
    let bytes = patched.as_deref().unwrap_or(bytes);
    let image_err = |message: String| Error::Image {
        what: what.to_string(),
        message,
    };
    if bytes.is_empty() {
        return Err(image_err("no bytes".into()));
    }
    let (w, h) = reader(bytes, what)?
        .into_dimensions()
        .map_err(|e| image_err(e.to_string()))?;
    if w == 0 || h == 0 {
        return Err(image_err(format!("has zero size ({w}×{h})")));
    }
    Ok((w, h))
}

/// `image` knows Radiance files by the `#?RADIANCE` signature only; `#?RGBE` is the
/// other common spelling of the same header: such bytes with the signature replaced.
fn radiance_patched(bytes: &[u8]) -> Option<Vec<u8>> {
    bytes
        .strip_prefix(b"#?RGBE")
        .map(|rest| [b"#?RADIANCE".as_slice(), rest].concat())
}

/// A reader of `bytes` in the format they show, refused unless it is one lensfit reads.
fn reader<'b>(bytes: &'b [u8], what: &str) -> Result<ImageReader<Cursor<&'b [u8]>>> {
    let r = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::Image {
            what: what.to_string(),
            message: e.to_string(),
        })?;
    match r.format() {
        Some(ImageFormat::Png | ImageFormat::Jpeg | ImageFormat::Hdr | ImageFormat::OpenExr) => {
            Ok(r)
        }
        Some(other) => Err(Error::UnsupportedFormat(format!(
            "{what}: {other:?} images are not supported (PNG, JPEG, Radiance HDR or OpenEXR)"
        ))),
        None => Err(Error::UnsupportedFormat(format!(
            "{what}: not a PNG, JPEG, Radiance HDR or OpenEXR image"
        ))),
    }
}

fn to_linear(img: DynamicImage, what: &str) -> Result<LinearImage> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let rgb: Vec<f32> = match img.color() {
        ColorType::Rgb32F | ColorType::Rgba32F => img.into_rgb32f().into_raw(),
        ColorType::L16 | ColorType::La16 | ColorType::Rgb16 | ColorType::Rgba16 => img
            .into_rgb16()
            .into_raw()
            .into_iter()
            .map(|v| srgb_to_linear(f32::from(v) / 65535.0))
            .collect(),
        _ => img
            .into_rgb8()
            .into_raw()
            .into_iter()
            .map(srgb8_to_linear)
            .collect(),
    };
    LinearImage::new(w, h, rgb).map_err(|e| Error::Image {
        what: what.to_string(),
        message: e.to_string(),
    })
}

/// Decodes six cube faces `px nx py ny pz nz` (PNG, JPEG, Radiance HDR or OpenEXR, each
/// sniffed from its bytes) into a cube map, with the default [`Limits`].
///
/// Errors: those of [`decode_image`], naming the face; [`Error::Image`] when a face is
/// not square or the faces differ in size.
///
/// ```
/// use lensfit::envmap::load_cube_images;
/// let garbage: &[u8] = b"not an image";
/// let err = load_cube_images([garbage; 6]).unwrap_err();
/// assert!(matches!(err, lensfit::Error::UnsupportedFormat(_)), "{err}");
/// ```
pub fn load_cube_images(faces: [&[u8]; 6]) -> Result<CubeMap> {
    load_cube_images_with(faces, &Limits::default())
}

/// [`load_cube_images`] with explicit limits.
pub fn load_cube_images_with(faces: [&[u8]; 6], limits: &Limits) -> Result<CubeMap> {
    let mut images = Vec::with_capacity(6);
    for (face, bytes) in Face::ALL.iter().zip(faces) {
        let what = format!("face {}", face.name());
        let img = decode_image(bytes, &what, limits.max_face_size, limits.max_face_size)?;
        images.push(img);
    }
    let faces: [FaceImage; 6] = images
        .try_into()
        .map_err(|_| Error::invalid("faces", "a cube map needs six faces"))?;
    CubeMap::from_faces_with(faces, limits)
}

/// Decodes an equirectangular map (PNG, JPEG, Radiance HDR or OpenEXR), with the default
/// [`Limits`].
///
/// Errors: those of [`decode_image`]; [`Error::Image`] for a height below 2.
pub fn load_equirect_image(bytes: &[u8]) -> Result<Equirect> {
    load_equirect_image_with(bytes, &Limits::default())
}

/// [`load_equirect_image`] with explicit limits.
pub fn load_equirect_image_with(bytes: &[u8], limits: &Limits) -> Result<Equirect> {
    let img = decode_image(
        bytes,
        "equirect",
        limits.max_equirect_width,
        limits.max_equirect_height,
    )?;
    Equirect::new_with(img, limits)
}
