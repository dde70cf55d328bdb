//! A small reader and writer for NumPy `.npy` arrays (format versions 1.0–3.0).
//!
//! Owns: the byte format only — the magic string, the little header dictionary
//! (`descr`, `fortran_order`, `shape`) and the packed element data. Elements are
//! `f32`, `f64`, `i16`, `i32` or `u8`, either byte order on reading, little-endian on
//! writing. Works on bytes and does no IO; the CLI writes `--directions` files with
//! [`write()`] and the tests read the reference `*_dirs.npy` / `*_nhits.npy` with [`read()`].
//!
//! ```
//! use lensfit::render::npy;
//! let bytes = npy::write(&[2, 3], &[0.0f32, 1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
//! let back: npy::Npy<f32> = npy::read(&bytes).unwrap();
//! assert_eq!(back.shape, vec![2, 3]);
//! assert_eq!(back.data[4], 4.0);
//! ```

use crate::error::{Error, Result};

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// An element type an `.npy` file can hold here.
pub trait Element: Copy + Sized + sealed::Sealed {
    /// The NumPy type character and size (`f4`, `i2`, …) without the byte-order mark.
    const KIND: &'static str;
    /// Bytes per element.
    const SIZE: usize;
    /// Decodes one element from exactly [`Element::SIZE`] bytes.
    fn decode(bytes: &[u8], little_endian: bool) -> Self;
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
            fn decode(bytes: &[u8], little_endian: bool) -> Self {
                let mut raw = [0u8; std::mem::size_of::<$t>()];
                raw.copy_from_slice(bytes);
                if little_endian {
                    <$t>::from_le_bytes(raw)
                } else {
                    <$t>::from_be_bytes(raw)
                }
            }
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

/// A C-ordered (row-major) array read from or written to `.npy`.
#[derive(Clone, Debug, PartialEq)]
pub struct Npy<T> {
    /// The array's shape, outermost axis first.
    pub shape: Vec<usize>,
    /// The elements in C (row-major) order; `data.len()` is the product of `shape`.
    pub data: Vec<T>,
}

fn bad(message: impl Into<String>) -> Error {
    Error::Parse {
        format: "npy",
        message: message.into(),
    }
}

/// Parses an `.npy` file of element type `T`.
///
/// Errors ([`Error::Parse`]): a wrong magic string or version, a malformed header, a
/// Fortran-ordered array, an element type other than `T`, or too few data bytes.
pub fn read<T: Element>(bytes: &[u8]) -> Result<Npy<T>> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(bad("not an .npy file (bad magic string)"));
    }
    let major = bytes[6];
    let (header_len, header_start): (usize, usize) = match major {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 => {
            let raw = bytes
                .get(8..12)
                .ok_or_else(|| bad("truncated header length"))?;
            let len = u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]);
            (
                usize::try_from(len).map_err(|_| bad("header too long"))?,
                12,
            )
        }
        v => return Err(bad(format!("unsupported format version {v}"))),
    };
    let header_end = header_start
        .checked_add(header_len)
        .ok_or_else(|| bad("header too long"))?;
    let header = bytes
        .get(header_start..header_end)
        .ok_or_else(|| bad("truncated header"))?;
    let header = std::str::from_utf8(header).map_err(|_| bad("header is not text"))?;

    let descr = dict_value(header, "descr")?;
    let descr = descr.trim().trim_matches(|c| c == '\'' || c == '"');
    let (order, kind) = descr.split_at(descr.len().min(1));
    let little_endian = match order {
        "<" => true,
        ">" => false,
        "|" | "=" => cfg!(target_endian = "little"),
        _ => return Err(bad(format!("unknown byte order in descr {descr:?}"))),
    };
    if kind != T::KIND {
        return Err(bad(format!(
            "element type {descr:?}, expected {:?}",
            T::KIND
        )));
    }
    if dict_value(header, "fortran_order")?.trim() != "False" {
        return Err(bad("Fortran-ordered arrays are not supported"));
    }
    let shape = parse_shape(dict_value(header, "shape")?)?;
    let count = shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| bad("shape overflows"))?;
    let need = count
        .checked_mul(T::SIZE)
        .ok_or_else(|| bad("shape overflows"))?;
    let body = &bytes[header_end..];
    if body.len() < need {
        return Err(bad(format!(
            "{} data bytes for shape {shape:?}, expected {need}",
            body.len()
        )));
    }
    let data = body[..need]
        .chunks_exact(T::SIZE)
        .map(|c| T::decode(c, little_endian))
        .collect();
    Ok(Npy { shape, data })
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

/// The text of `key`'s value in the header dictionary, up to the next top-level comma.
fn dict_value<'a>(header: &'a str, key: &str) -> Result<&'a str> {
    let start = [format!("'{key}'"), format!("\"{key}\"")]
        .iter()
        .find_map(|k| header.find(k.as_str()).map(|i| i + k.len()))
        .ok_or_else(|| bad(format!("header has no {key:?}")))?;
    let rest = header[start..].trim_start();
    let rest = rest
        .strip_prefix(':')
        .ok_or_else(|| bad(format!("no ':' after {key:?}")))?;
    let mut depth = 0i32;
    for (i, ch) in rest.char_indices() {
        match ch {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' | '}' if depth == 0 => return Ok(&rest[..i]),
            _ => {}
        }
    }
    Err(bad(format!("unterminated value for {key:?}")))
}

fn parse_shape(text: &str) -> Result<Vec<usize>> {
    let inner = text
        .trim()
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| bad(format!("shape {text:?} is not a tuple")))?;
    inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.trim_end_matches('L')
                .parse::<usize>()
                .map_err(|_| bad(format!("bad dimension {s:?} in shape")))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_f32_and_i16() {
        let data: Vec<f32> = (0..24).map(|i| i as f32 * 0.5 - 3.0).collect();
        let bytes = write(&[2, 4, 3], &data).unwrap();
        assert_eq!(bytes.len() % 64, (24 * 4) % 64, "data starts 64-aligned");
        let back: Npy<f32> = read(&bytes).unwrap();
        assert_eq!(back.shape, vec![2, 4, 3]);
        assert_eq!(back.data, data);

        let ints: Vec<i16> = vec![-2, 0, 7];
        let back: Npy<i16> = read(&write(&[3], &ints).unwrap()).unwrap();
        assert_eq!(back.shape, vec![3]);
        assert_eq!(back.data, ints);
    }

    #[test]
    fn reads_numpy_header_literally() {
        // The header exactly as numpy 2 writes it for an int16 (2, 2) array.
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        let mut header = "{'descr': '<i2', 'fortran_order': False, 'shape': (2, 2), }".to_string();
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        for v in [1i16, -1, 300, 2] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let a: Npy<i16> = read(&bytes).unwrap();
        assert_eq!(a.shape, vec![2, 2]);
        assert_eq!(a.data, vec![1, -1, 300, 2]);
    }

    #[test]
    fn big_endian_and_scalar_shapes() {
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        let header = "{'descr': '>f4', 'fortran_order': False, 'shape': (1,), }\n";
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        bytes.extend_from_slice(&1.5f32.to_be_bytes());
        let a: Npy<f32> = read(&bytes).unwrap();
        assert_eq!(a.data, vec![1.5]);
    }

    #[test]
    fn rejects_bad_input_with_reasons() {
        let good = write(&[2], &[1.0f32, 2.0]).unwrap();
        let err = read::<i16>(&good).unwrap_err().to_string();
        assert!(err.contains("element type"), "{err}");
        let err = read::<f32>(&good[..good.len() - 1])
            .unwrap_err()
            .to_string();
        assert!(err.contains("data bytes"), "{err}");
        let err = read::<f32>(b"PK\x03\x04 not npy").unwrap_err().to_string();
        assert!(err.contains("magic"), "{err}");
        let mut fortran = good.clone();
        let at = fortran.windows(5).position(|w| w == b"False").unwrap();
        fortran[at..at + 5].copy_from_slice(b"True ");
        let err = read::<f32>(&fortran).unwrap_err().to_string();
        assert!(err.contains("Fortran"), "{err}");
        assert!(write(&[3], &[1.0f32]).is_err());
        // Every truncation of a valid file is an error, never a panic.
        for n in 0..good.len() {
            assert!(read::<f32>(&good[..n]).is_err(), "truncated at {n}");
        }
    }
}
