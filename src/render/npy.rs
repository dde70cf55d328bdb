//! A small writer of NumPy `.npy` arrays (format 1.0, or 2.0 for a long header).
//!
//! Owns: the byte format only — the magic string, the little header dictionary
//! (`descr`, `fortran_order`, `shape`) and the packed little-endian element data of
//! `f32`, `f64`, `i16`, `i32` or `u8`. Works on bytes and does no IO; the CLI writes
//! `--directions` files with [`write()`]. lensfit reads no `.npy` (the tests read the
//! reference arrays, and this writer's output, with the `npyz` crate).
//!
//! ```
//! use lensfit::render::npy;
//! let bytes = npy::write(&[2, 3], &[0.0f32, 1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
//! assert!(bytes.starts_with(b"\x93NUMPY\x01\x00"));
//! assert_eq!(bytes.len(), 128 + 6 * 4);
//! ```

use crate::error::{Error, Result};

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// An element type an `.npy` file can hold here.
pub trait Element: Copy + Sized + sealed::Sealed {
    /// The NumPy type character and size (`f4`, `i2`, …) without the byte-order mark.
    const KIND: &'static str;
    /// Bytes per element.
    const SIZE: usize;
    /// Appends the little-endian encoding of `self`.
    fn encode_le(self, out: &mut Vec<u8>);
}

mod sealed {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
    impl Sealed for i16 {}
    impl Sealed for i32 {}
    impl Sealed for u8 {}
}

macro_rules! element {
    ($t:ty, $kind:literal) => {
        impl Element for $t {
            const KIND: &'static str = $kind;
            const SIZE: usize = std::mem::size_of::<$t>();
            fn encode_le(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
        }
    };
}
element!(f32, "f4");
element!(f64, "f8");
element!(i16, "i2");
element!(i32, "i4");
element!(u8, "u1");

fn bad(message: impl Into<String>) -> Error {
    Error::Parse {
        format: "npy",
        message: message.into(),
    }
}

/// Encodes a C-ordered array as an `.npy` (format 1.0, or 2.0 if the header needs it).
///
/// Errors: [`Error::InvalidParameter`] when `data.len()` is not the product of `shape`.
pub fn write<T: Element>(shape: &[usize], data: &[T]) -> Result<Vec<u8>> {
    let count = shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
    if count != Some(data.len()) {
        return Err(Error::invalid(
            "npy shape",
            format!("shape {shape:?} does not hold {} elements", data.len()),
        ));
    }
    let dims: Vec<String> = shape.iter().map(ToString::to_string).collect();
    let shape_text = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header = format!(
        "{{'descr': '<{}', 'fortran_order': False, 'shape': {shape_text}, }}",
        T::KIND
    );
    // Pad with spaces and a final newline so the data starts on a 64-byte boundary.
    let (version, prefix) = if header.len() + 11 <= usize::from(u16::MAX) {
        (1u8, 10usize)
    } else {
        (2u8, 12usize)
    };
    let total = (prefix + header.len() + 1).div_ceil(64) * 64;
    while prefix + header.len() + 1 < total {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(total + data.len() * T::SIZE);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[version, 0]);
    if version == 1 {
        let len = u16::try_from(header.len()).map_err(|_| bad("header too long"))?;
        out.extend_from_slice(&len.to_le_bytes());
    } else {
        let len = u32::try_from(header.len()).map_err(|_| bad("header too long"))?;
        out.extend_from_slice(&len.to_le_bytes());
    }
    out.extend_from_slice(header.as_bytes());
    for &v in data {
        v.encode_le(&mut out);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `bytes` read back by `npyz`: shape, C order, elements.
    fn read_back<T: npyz::Deserialize>(bytes: &[u8]) -> (Vec<u64>, Vec<T>) {
        let file = npyz::NpyFile::new(bytes).unwrap();
        assert_eq!(file.order(), npyz::Order::C);
        (file.shape().to_vec(), file.into_vec().unwrap())
    }

    #[test]
    fn npyz_reads_back_every_element_type() {
        let data: Vec<f32> = (0..24).map(|i| i as f32 * 0.5 - 3.0).collect();
        let bytes = write(&[2, 4, 3], &data).unwrap();
        assert_eq!(bytes.len() % 64, (24 * 4) % 64, "data starts 64-aligned");
        assert_eq!(read_back::<f32>(&bytes), (vec![2, 4, 3], data));

        let ints = vec![-2i16, 0, 7];
        assert_eq!(
            read_back::<i16>(&write(&[3], &ints).unwrap()),
            (vec![3], ints)
        );
        let wide = vec![-1e300f64, 0.25, f64::MIN_POSITIVE, 3.0];
        let bytes = write(&[2, 2], &wide).unwrap();
        assert_eq!(read_back::<f64>(&bytes), (vec![2, 2], wide));
        let i32s = vec![i32::MIN, -1, i32::MAX];
        assert_eq!(
            read_back::<i32>(&write(&[1, 3], &i32s).unwrap()),
            (vec![1, 3], i32s)
        );
        let bytes = (0..=255u8).collect::<Vec<_>>();
        assert_eq!(
            read_back::<u8>(&write(&[256], &bytes).unwrap()),
            (vec![256], bytes)
        );
        // A 0-d array (one element) and an empty one.
        assert_eq!(
            read_back::<f32>(&write(&[], &[1.5f32]).unwrap()),
            (vec![], vec![1.5])
        );
        assert_eq!(
            read_back::<f32>(&write::<f32>(&[0, 3], &[]).unwrap()),
            (vec![0, 3], vec![])
        );
    }

    #[test]
    fn long_headers_switch_to_format_2() {
        // 30 000 unit axes: the header outgrows format 1.0's u16 length.
        let shape = vec![1usize; 30_000];
        let bytes = write(&shape, &[7i16]).unwrap();
        assert_eq!(&bytes[6..8], &[2, 0]);
        let (got, data) = read_back::<i16>(&bytes);
        assert_eq!((got.len(), data), (30_000, vec![7]));
    }

    #[test]
    fn npyz_refuses_another_element_type() {
        let bytes = write(&[2], &[1.0f32, 2.0]).unwrap();
        let file = npyz::NpyFile::new(&bytes[..]).unwrap();
        assert!(file.into_vec::<i16>().is_err());
    }

    #[test]
    fn shape_must_hold_the_data() {
        assert!(matches!(
            write(&[3], &[1.0f32]),
            Err(Error::InvalidParameter { .. })
        ));
        assert!(write(&[usize::MAX, 2], &[1u8]).is_err());
    }
}
