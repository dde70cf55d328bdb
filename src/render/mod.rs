//! The renderer: one z-buffer pass over a validated [`scene::Scene`], refraction through
//! the translucent objects by any of the refraction models, environment lookups, and the
//! output encodings (sRGB PNG, `.npy` exit directions).
//!
//! Owns: [`scene`] (scene JSON → validated `Scene`) and the output writers.
//!
//! Contact points: the CLI and the HTTP server parse a scene and call the renderer; the
//! ground-truth tracer reads [`scene::Scene::objects`].

pub mod camera;
pub mod raster;
pub mod scene;

/// Encodes a float32 array as a NumPy `.npy` file (format 1.0, little-endian `<f4`,
/// C order), e.g. `shape = [height, width, 3]` for per-pixel directions.
///
/// Returns an error when `data.len()` is not the product of `shape`.
///
/// ```
/// let npy = lensfit::render::npy_f32(&[1, 2], &[1.0, 2.0]).unwrap();
/// assert!(npy.starts_with(b"\x93NUMPY\x01\x00"));
/// assert_eq!(npy.len() % 64, 8); // 64-byte aligned header, then 2 × 4 bytes
/// ```
pub fn npy_f32(shape: &[usize], data: &[f32]) -> crate::Result<Vec<u8>> {
    let n: usize = shape.iter().product();
    if n != data.len() {
        return Err(crate::Error::invalid(
            "npy shape",
            format!("{shape:?} holds {n} values, got {}", data.len()),
        ));
    }
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_str = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape_str}, }}");
    // magic (6) + version (2) + header length (2) + header, padded with spaces so the data
    // starts on a 64-byte boundary, ending in '\n'.
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + 4 * data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    let len = u16::try_from(header.len()).map_err(|_| {
        crate::Error::invalid("npy shape", format!("{shape:?} makes too long a header"))
    })?;
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_header_is_numpy_format_1() {
        let data: Vec<f32> = (0..24).map(|i| i as f32 * 0.5).collect();
        let npy = npy_f32(&[2, 4, 3], &data).unwrap();
        assert_eq!(&npy[..8], b"\x93NUMPY\x01\x00");
        let hlen = u16::from_le_bytes([npy[8], npy[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        let header = std::str::from_utf8(&npy[10..10 + hlen]).unwrap();
        assert!(
            header.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 4, 3), }")
        );
        assert!(header.ends_with('\n'));
        let body = &npy[10 + hlen..];
        assert_eq!(body.len(), 24 * 4);
        let back: Vec<f32> = body
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        assert_eq!(back, data);
        assert!(npy_f32(&[2, 2], &data).is_err());
        let one = npy_f32(&[3], &[1.0, 2.0, 3.0]).unwrap();
        let hlen = u16::from_le_bytes([one[8], one[9]]) as usize;
        let header = std::str::from_utf8(&one[10..10 + hlen]).unwrap();
        assert!(header.contains("'shape': (3,)"), "{header}");
    }
}
