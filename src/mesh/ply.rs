//! Stanford PLY, ASCII and binary (either byte order), through `ply-rs-bw`.
//!
//! Reads the `vertex` element's `x y z` (any scalar type, `float` or `double` alike)
//! and, when all three are declared, its `nx ny nz` normals; the `face` element's
//! `vertex_indices` (or `vertex_index`) list with any count and index types,
//! n-gons triangulated as fans; and `tristrips` elements, whose lists are strips
//! separated by `-1` restarts with the winding alternating along each strip (scanned
//! meshes such as `igea.ply` store their faces this way). Other elements and
//! properties are read past and ignored. Element counts are checked against
//! [`LoadLimits`] from the header, before the payload is read, and against the bytes
//! left in the file: an element needs at least one byte per item in ASCII and the sum of
//! its scalars' and list counts' sizes in binary, so no header can declare more items
//! than the payload could hold. A binary element without properties occupies no bytes
//! and is skipped without counting through it.

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    ElementDef, Encoding, Header, Property, PropertyAccess, PropertyAccessResult, PropertyType,
    ScalarType,
};

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::{LoadLimits, Mesh};

/// Parses PLY bytes into a mesh.
///
/// Errors: [`Error::Parse`] for a malformed header or payload (truncated data, a
/// list where a scalar belongs, a vertex element without `x y z`, a face element
/// without an index list, a face of fewer than three vertices, a negative index),
/// [`Error::TooLarge`] from the header's counts, [`Error::EmptyMesh`] without a
/// `vertex` element, and the validation errors of [`Mesh::new`].
pub fn load_bytes(bytes: &[u8], limits: &LoadLimits) -> Result<Mesh> {
    let mut reader = Reader::new(bytes);
    let header = Parser::<Ignored>::new()
        .read_header(&mut reader)
        .map_err(parse_error)?;

    let mut positions: Option<Vec<Vec3>> = None;
    let mut normals: Option<Vec<Vec3>> = None;
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    for (name, def) in &header.elements {
        match name.as_str() {
            "vertex" if positions.is_none() => {
                limits.check_vertices(def.count as u64)?;
                for axis in ["x", "y", "z"] {
                    if !matches!(
                        def.properties.get(axis).map(|p| &p.data_type),
                        Some(PropertyType::Scalar(_))
                    ) {
                        return Err(malformed(format!(
                            "the vertex element has no scalar property {axis:?}"
                        )));
                    }
                }
                let has_normals = ["nx", "ny", "nz"].iter().all(|n| {
                    matches!(
                        def.properties.get(*n).map(|p| &p.data_type),
                        Some(PropertyType::Scalar(_))
                    )
                });
                let vertices = read::<Vertex>(&mut reader, def, &header)?;
                positions = Some(vertices.iter().map(|v| v.p).collect());
                if has_normals {
                    normals = Some(vertices.iter().map(|v| v.n).collect());
                }
            }
            "face" | "tristrips" => {
                let list = index_list_name(def)?;
                if name == "face" {
                    limits.check_triangles(def.count as u64)?;
                }
                let faces = read::<IndexList>(&mut reader, def, &header)?;
                for (i, face) in faces.iter().enumerate() {
                    if !face.seen {
                        return Err(malformed(format!("{name} {i} has no {list} list")));
                    }
                    if name == "face" {
                        push_polygon(&mut triangles, &face.indices, i)?;
                    } else {
                        push_strips(&mut triangles, &face.indices, i)?;
                    }
                    limits.check_triangles(triangles.len() as u64)?;
                }
            }
            // A binary element without properties: nothing to read, whatever its count.
            _ if least_bytes(def, header.encoding) == 0 => {}
            _ => {
                read::<Ignored>(&mut reader, def, &header)?;
            }
        }
    }
    let positions = positions.ok_or(Error::EmptyMesh)?;
    let mesh = Mesh::new(positions, triangles)?;
    Ok(match normals {
        Some(n) => mesh.with_normals(n),
        None => mesh,
    })
}

/// The fewest bytes one item of `def` takes in the payload: a line (at least its
/// newline) in ASCII; in binary, its scalars and its lists' counts (a list may be empty).
fn least_bytes(def: &ElementDef, encoding: Encoding) -> u64 {
    if encoding == Encoding::Ascii {
        return 1;
    }
    def.properties
        .values()
        .map(|p| match &p.data_type {
            PropertyType::Scalar(t) | PropertyType::List(t, _) => scalar_size(t),
        })
        .sum()
}

fn scalar_size(t: &ScalarType) -> u64 {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// Reads every item of `def`, once the bytes left could hold them.
fn read<E: PropertyAccess>(
    reader: &mut Reader<&[u8]>,
    def: &ElementDef,
    header: &Header,
) -> Result<Vec<E>> {
    let least = least_bytes(def, header.encoding);
    let left = reader.get_ref().len() as u64;
    if (def.count as u64).saturating_mul(least) > left {
        return Err(malformed(format!(
            "the header declares {} {} elements of at least {least} bytes each, \
             but only {left} bytes of data follow",
            def.count, def.name
        )));
    }
    Parser::<E>::new()
        .read_payload_for_element(reader, def, header)
        .map_err(parse_error)
}

/// The parser's message on one line: it writes the line it failed on (quoted, with its
/// newline) and each cause on lines of their own. Each part is cut to 200 characters, so
/// that a long line of the file is not echoed whole.
fn parse_error(e: ply_rs_bw::parser::ParseError) -> Error {
    let text = e.to_string().replace("\r\n'", "'").replace("\n'", "'");
    let parts: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(|l| match l.char_indices().nth(200) {
            Some((cut, _)) => format!("{}…", &l[..cut]),
            None => l.to_string(),
        })
        .collect();
    malformed(parts.join("; "))
}

fn malformed(message: String) -> Error {
    Error::Parse {
        format: "PLY",
        message,
    }
}

/// The name of an element's vertex-index list property.
fn index_list_name(def: &ElementDef) -> Result<&'static str> {
    for name in ["vertex_indices", "vertex_index"] {
        if let Some(p) = def.properties.get(name) {
            return match p.data_type {
                PropertyType::List(_, _) => Ok(name),
                PropertyType::Scalar(_) => Err(malformed(format!(
                    "{}'s {name} is a scalar, not a list",
                    def.name
                ))),
            };
        }
    }
    Err(malformed(format!(
        "the {} element has no vertex_indices list",
        def.name
    )))
}

fn to_index(i: i64, element: usize, what: &str) -> Result<u32> {
    u32::try_from(i).map_err(|_| malformed(format!("{what} {element} has the vertex index {i}")))
}

/// A polygon as a fan of triangles.
fn push_polygon(out: &mut Vec<[u32; 3]>, indices: &[i64], face: usize) -> Result<()> {
    if indices.len() < 3 {
        return Err(malformed(format!(
            "face {face} has {} vertices; a face needs at least 3",
            indices.len()
        )));
    }
    let v: Vec<u32> = indices
        .iter()
        .map(|&i| to_index(i, face, "face"))
        .collect::<Result<_>>()?;
    for w in v[1..].windows(2) {
        out.push([v[0], w[0], w[1]]);
    }
    Ok(())
}

/// Triangle strips separated by `-1`: triangle `k` of a strip is `(s[k], s[k+1], s[k+2])`
/// for even `k` and `(s[k+1], s[k], s[k+2])` for odd `k`, so all keep one orientation.
/// The repeated indices strips use to turn corners give zero-area triangles, which
/// validation drops.
fn push_strips(out: &mut Vec<[u32; 3]>, indices: &[i64], element: usize) -> Result<()> {
    for strip in indices.split(|&i| i == -1) {
        let s: Vec<u32> = strip
            .iter()
            .map(|&i| to_index(i, element, "tristrips"))
            .collect::<Result<_>>()?;
        for (k, w) in s.windows(3).enumerate() {
            out.push(if k % 2 == 0 {
                [w[0], w[1], w[2]]
            } else {
                [w[1], w[0], w[2]]
            });
        }
    }
    Ok(())
}

/// An element whose every property is read past.
struct Ignored;

impl PropertyAccess for Ignored {
    fn new() -> Self {
        Ignored
    }
}

/// One `vertex`: position and (when declared) normal, any scalar types.
struct Vertex {
    p: Vec3,
    n: Vec3,
}

impl Vertex {
    fn set(&mut self, name: &str, value: f64) -> PropertyAccessResult {
        let slot = match name {
            "x" => &mut self.p.x,
            "y" => &mut self.p.y,
            "z" => &mut self.p.z,
            "nx" => &mut self.n.x,
            "ny" => &mut self.n.y,
            "nz" => &mut self.n.z,
            _ => return PropertyAccessResult::Ignored,
        };
        *slot = value;
        PropertyAccessResult::Set
    }
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex {
            p: Vec3::zeros(),
            n: Vec3::zeros(),
        }
    }

    fn set_float(&mut self, name: &str, value: f32) -> PropertyAccessResult {
        self.set(name, f64::from(value))
    }

    fn set_double(&mut self, name: &str, value: f64) -> PropertyAccessResult {
        self.set(name, value)
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let value = match property {
            Property::Char(v) => f64::from(v),
            Property::UChar(v) => f64::from(v),
            Property::Short(v) => f64::from(v),
            Property::UShort(v) => f64::from(v),
            Property::Int(v) => f64::from(v),
            Property::UInt(v) => f64::from(v),
            Property::Float(v) => f64::from(v),
            Property::Double(v) => v,
            _ => return PropertyAccessResult::Ignored,
        };
        self.set(name, value)
    }
}

/// One `face` or `tristrips` element: its index list, whatever the integer types.
struct IndexList {
    indices: Vec<i64>,
    seen: bool,
}

impl IndexList {
    fn take(&mut self, name: &str, values: impl Iterator<Item = i64>) -> PropertyAccessResult {
        if name != "vertex_indices" && name != "vertex_index" {
            return PropertyAccessResult::Ignored;
        }
        self.indices.clear();
        self.indices.extend(values);
        self.seen = true;
        PropertyAccessResult::Set
    }

    fn is_index_list(name: &str) -> bool {
        name == "vertex_indices" || name == "vertex_index"
    }
}

impl PropertyAccess for IndexList {
    fn new() -> Self {
        IndexList {
            indices: Vec::new(),
            seen: false,
        }
    }

    fn set_list_char(&mut self, name: &str, v: Vec<i8>) -> PropertyAccessResult {
        self.take(name, v.into_iter().map(i64::from))
    }
    fn set_list_uchar(&mut self, name: &str, v: Vec<u8>) -> PropertyAccessResult {
        self.take(name, v.into_iter().map(i64::from))
    }
    fn set_list_short(&mut self, name: &str, v: Vec<i16>) -> PropertyAccessResult {
        self.take(name, v.into_iter().map(i64::from))
    }
    fn set_list_ushort(&mut self, name: &str, v: Vec<u16>) -> PropertyAccessResult {
        self.take(name, v.into_iter().map(i64::from))
    }
    fn set_list_int(&mut self, name: &str, v: Vec<i32>) -> PropertyAccessResult {
        self.take(name, v.into_iter().map(i64::from))
    }
    fn set_list_uint(&mut self, name: &str, v: Vec<u32>) -> PropertyAccessResult {
        self.take(name, v.into_iter().map(i64::from))
    }
    fn set_list_float(&mut self, name: &str, _: Vec<f32>) -> PropertyAccessResult {
        float_list(name)
    }
    fn set_list_double(&mut self, name: &str, _: Vec<f64>) -> PropertyAccessResult {
        float_list(name)
    }
}

/// Vertex indices stored as floating-point numbers are refused; other float lists are ignored.
fn float_list(name: &str) -> PropertyAccessResult {
    if IndexList::is_index_list(name) {
        PropertyAccessResult::UnsupportedType
    } else {
        PropertyAccessResult::Ignored
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strips_alternate_and_restart() {
        let mut t = Vec::new();
        push_strips(&mut t, &[0, 1, 2, 3, -1, 4, 5, 6], 0).unwrap();
        assert_eq!(t, vec![[0, 1, 2], [2, 1, 3], [4, 5, 6]]);
        assert!(push_strips(&mut t, &[0, 1, -2], 0).is_err());
    }

    #[test]
    fn polygons_are_fans() {
        let mut t = Vec::new();
        push_polygon(&mut t, &[4, 5, 6, 7, 8], 0).unwrap();
        assert_eq!(t, vec![[4, 5, 6], [4, 6, 7], [4, 7, 8]]);
        assert!(push_polygon(&mut t, &[1, 2], 0).is_err());
    }
}
