//! Wavefront OBJ: a parallel parser of `v`, `vn` and `f` statements, and
//! [`write_obj`].
//!
//! The parser keeps the vertices as written (every `v` line, in order, whether or not
//! a face uses it), merges every object and group into one mesh, triangulates n-gons
//! as fans `(0, i, i+1)`, and ignores texture coordinates, materials (`mtllib` is
//! never opened), smoothing groups, points, lines and free-form geometry. Positive,
//! negative (relative) and forward face indices are all accepted; `\` line
//! continuations are joined.
//!
//! OBJ is line based, so the buffer is cut at line boundaries into chunks parsed in
//! parallel. A first pass counts each chunk's `v`, `vn` and `f` lines: that gives
//! every chunk the number of vertices defined before it (to resolve relative indices)
//! and gives [`LoadLimits`] the counts before the large buffers are allocated.
//!
//! Normals: when every face corner names a `vn`, and every vertex is given one normal
//! throughout, the mesh gets per-vertex normals; when a vertex has different normals at
//! different corners (a hard edge), per-corner normals; when faces name none but there
//! is exactly one `vn` per `v`, those are taken per vertex; otherwise none.

use std::fmt::Write as _;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::{LoadLimits, Mesh, PAR_MIN_LEN};

/// Statement keywords of the OBJ specification (geometry, grouping, display and
/// free-form statements); used to recognise OBJ text.
const KEYWORDS: &[&[u8]] = &[
    b"v",
    b"vt",
    b"vn",
    b"vp",
    b"f",
    b"fo",
    b"l",
    b"p",
    b"o",
    b"g",
    b"s",
    b"mg",
    b"usemtl",
    b"mtllib",
    b"usemap",
    b"maplib",
    b"cstype",
    b"deg",
    b"bmat",
    b"step",
    b"curv",
    b"curv2",
    b"surf",
    b"parm",
    b"trim",
    b"hole",
    b"scrv",
    b"sp",
    b"end",
    b"con",
    b"shadow_obj",
    b"trace_obj",
    b"ctech",
    b"stech",
    b"bevel",
    b"c_interp",
    b"d_interp",
    b"lod",
    b"call",
    b"csh",
];

/// Whether `keyword` is an OBJ statement keyword.
pub(crate) fn is_obj_keyword(keyword: &[u8]) -> bool {
    KEYWORDS.contains(&keyword)
}

/// Chunks smaller than this are not worth a thread.
const MIN_CHUNK: usize = 256 * 1024;

/// Parses OBJ text into one merged mesh, checking `limits` against the counts of
/// `v` and `f` lines before allocating for them.
///
/// Errors: [`Error::Parse`] naming the line for a malformed statement (a coordinate
/// that is not a number, a face with fewer than three corners, index 0, a relative
/// index reaching before the first vertex, a normal index out of range, bytes that
/// are not OBJ text), [`Error::IndexOutOfRange`] for a vertex index past the last
/// vertex, [`Error::TooLarge`], and the validation errors of [`Mesh::new`]
/// (a `NaN` or `inf` coordinate is [`Error::NonFiniteVertex`]).
pub fn load_bytes(bytes: &[u8], limits: &LoadLimits) -> Result<Mesh> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let threads = rayon::current_num_threads().max(1);
    let target = (bytes.len() / (threads * 4)).max(MIN_CHUNK);
    let ranges = split_chunks(bytes, target);
    let chunks: Vec<&[u8]> = ranges.iter().map(|&(s, e)| &bytes[s..e]).collect();

    let counts: Vec<Counts> = chunks.par_iter().map(|c| count_chunk(c)).collect();
    let mut ctx = Vec::with_capacity(chunks.len());
    let mut total = Counts::default();
    for c in &counts {
        ctx.push(total);
        total.lines += c.lines;
        total.v += c.v;
        total.vn += c.vn;
        total.f += c.f;
    }
    limits.check_vertices(total.v as u64)?;
    // Each face line gives at least one triangle: a first, cheap bound.
    limits.check_triangles(total.f as u64)?;

    let totals = Totals {
        v: total.v,
        vn: total.vn,
    };
    // Every chunk writes its `v` and `vn` straight into its share of the final buffers.
    let mut positions = vec![Vec3::zeros(); total.v];
    let mut normals = vec![Vec3::zeros(); total.vn];
    let mut targets = Vec::with_capacity(chunks.len());
    let (mut p_rest, mut n_rest) = (positions.as_mut_slice(), normals.as_mut_slice());
    for c in &counts {
        let (p, p_tail) = p_rest.split_at_mut(c.v);
        let (n, n_tail) = n_rest.split_at_mut(c.vn);
        targets.push((p, n));
        (p_rest, n_rest) = (p_tail, n_tail);
    }
    let outs: Vec<std::result::Result<ChunkOut, ChunkError>> = chunks
        .par_iter()
        .zip(targets.into_par_iter())
        .zip(ctx.par_iter().zip(counts.par_iter()))
        .map(|((chunk, (p, n)), (before, own))| parse_chunk(chunk, before, own.f, &totals, p, n))
        .collect();

    let mut tri_base = 0usize;
    let mut parsed = Vec::with_capacity(outs.len());
    for out in outs {
        match out {
            Ok(out) => {
                tri_base += out.tris.len();
                parsed.push(out);
            }
            Err(ChunkError::Line { line, message }) => {
                return Err(Error::Parse {
                    format: "OBJ",
                    message: format!("line {line}: {message}"),
                });
            }
            Err(ChunkError::Index { local_tri, index }) => {
                return Err(Error::IndexOutOfRange {
                    triangle: tri_base + local_tri,
                    index,
                    count: total.v,
                });
            }
        }
    }
    limits.check_triangles(tri_base as u64)?;

    let mut triangles = Vec::with_capacity(tri_base);
    let with_vn: usize = parsed.iter().map(|c| c.corners_with_vn).sum();
    let without_vn: usize = parsed.iter().map(|c| c.corners_without_vn).sum();
    let corner_vn = with_vn > 0 && without_vn == 0;
    let mut tri_vn = Vec::with_capacity(if corner_vn { tri_base } else { 0 });
    for c in parsed {
        triangles.extend_from_slice(&c.tris);
        if corner_vn {
            tri_vn.extend_from_slice(&c.tri_vn);
        }
    }

    if corner_vn {
        match per_vertex_normals(positions.len(), &triangles, &tri_vn, &normals) {
            Some(per_vertex) => Ok(Mesh::new(positions, triangles)?.with_normals(per_vertex)),
            None => {
                let corners = tri_vn
                    .par_iter()
                    .with_min_len(PAR_MIN_LEN)
                    .map(|t| t.map(|n| normals[n as usize]))
                    .collect();
                Mesh::with_corner_normals(positions, triangles, corners)
            }
        }
    } else if with_vn == 0 && !normals.is_empty() && normals.len() == positions.len() {
        Ok(Mesh::new(positions, triangles)?.with_normals(normals))
    } else {
        Mesh::new(positions, triangles)
    }
}

/// One normal per vertex when every vertex is given the same normal (by index or by
/// value) at all its corners; vertices no face uses get `+z`, which nothing reads.
fn per_vertex_normals(
    vertex_count: usize,
    triangles: &[[u32; 3]],
    tri_vn: &[[u32; 3]],
    normals: &[Vec3],
) -> Option<Vec<Vec3>> {
    const UNSET: u32 = u32::MAX;
    let mut chosen = vec![UNSET; vertex_count];
    for (t, n) in triangles.iter().zip(tri_vn) {
        for (&v, &k) in t.iter().zip(n) {
            let slot = &mut chosen[v as usize];
            if *slot == UNSET {
                *slot = k;
            } else if *slot != k && normals[*slot as usize] != normals[k as usize] {
                return None;
            }
        }
    }
    Some(
        chosen
            .into_iter()
            .map(|k| {
                if k == UNSET {
                    Vec3::z()
                } else {
                    normals[k as usize]
                }
            })
            .collect(),
    )
}

/// Line and statement counts of one chunk (or, summed, of everything before a chunk).
#[derive(Clone, Copy, Debug, Default)]
struct Counts {
    lines: usize,
    v: usize,
    vn: usize,
    f: usize,
}

/// Whole-file totals every chunk needs to check indices.
struct Totals {
    v: usize,
    vn: usize,
}

struct ChunkOut {
    tris: Vec<[u32; 3]>,
    tri_vn: Vec<[u32; 3]>,
    corners_with_vn: usize,
    corners_without_vn: usize,
}

enum ChunkError {
    /// A malformed statement at a (1-based) line of the file.
    Line { line: usize, message: String },
    /// A vertex index past the end, in the chunk's `local_tri`-th triangle.
    Index { local_tri: usize, index: u64 },
}

/// Cuts `bytes` into pieces of about `target` bytes that end at line boundaries
/// (never inside a `\`-continued line).
fn split_chunks(bytes: &[u8], target: usize) -> Vec<(usize, usize)> {
    let mut ranges = Vec::new();
    let mut start = 0;
    while start < bytes.len() {
        let mut end = (start + target).min(bytes.len());
        while end < bytes.len() {
            match memchr::memchr(b'\n', &bytes[end..]) {
                None => end = bytes.len(),
                Some(i) => {
                    let nl = end + i;
                    end = nl + 1;
                    if !ends_with_continuation(&bytes[start..nl]) {
                        break;
                    }
                }
            }
        }
        ranges.push((start, end));
        start = end;
    }
    ranges
}

fn strip_cr(line: &[u8]) -> &[u8] {
    line.strip_suffix(b"\r").unwrap_or(line)
}

fn ends_with_continuation(line: &[u8]) -> bool {
    strip_cr(line).ends_with(b"\\")
}

/// Calls `f(line_index, logical_line)` for each logical line (continuations joined
/// with a space), `line_index` counting physical lines from 0. Returns the number of
/// physical lines.
fn for_each_line<E>(
    buf: &[u8],
    mut f: impl FnMut(usize, &[u8]) -> std::result::Result<(), E>,
) -> std::result::Result<usize, E> {
    // One SIMD scan for all line ends (a `memchr` call per line costs more than the
    // search on lines this short).
    let mut ends = memchr::memchr_iter(b'\n', buf);
    let mut pos = 0;
    let mut line_no = 0;
    let mut joined = Vec::new();
    let mut next = |pos: &mut usize| -> (usize, usize) {
        let start = *pos;
        let end = ends.next().unwrap_or(buf.len());
        *pos = end + 1;
        (start, end)
    };
    while pos < buf.len() {
        let first = line_no;
        let (s, e) = next(&mut pos);
        let mut line = strip_cr(&buf[s..e]);
        line_no += 1;
        if line.ends_with(b"\\") {
            joined.clear();
            loop {
                joined.extend_from_slice(&line[..line.len() - 1]);
                joined.push(b' ');
                if pos >= buf.len() {
                    break;
                }
                let (s, e) = next(&mut pos);
                line = strip_cr(&buf[s..e]);
                line_no += 1;
                if !line.ends_with(b"\\") {
                    joined.extend_from_slice(line);
                    break;
                }
            }
            f(first, &joined)?;
        } else {
            f(first, line)?;
        }
    }
    Ok(line_no)
}

fn is_space(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\x0b' | b'\x0c' | b'\r')
}

/// The statement keyword of a line and the rest of it.
fn keyword(line: &[u8]) -> (&[u8], &[u8]) {
    let start = line
        .iter()
        .position(|&b| !is_space(b))
        .unwrap_or(line.len());
    let line = &line[start..];
    let end = line.iter().position(|&b| is_space(b)).unwrap_or(line.len());
    (&line[..end], &line[end..])
}

/// The whitespace-separated tokens of a statement's arguments, up to a `#` comment.
fn tokens(rest: &[u8]) -> Tokens<'_> {
    Tokens { rest }
}

struct Tokens<'a> {
    rest: &'a [u8],
}

impl<'a> Iterator for Tokens<'a> {
    type Item = &'a [u8];

    fn next(&mut self) -> Option<&'a [u8]> {
        let start = self.rest.iter().position(|&b| !is_space(b))?;
        let r = &self.rest[start..];
        if r[0] == b'#' {
            self.rest = &[];
            return None;
        }
        let end = r.iter().position(|&b| is_space(b)).unwrap_or(r.len());
        self.rest = &r[end..];
        Some(&r[..end])
    }
}

fn count_chunk(chunk: &[u8]) -> Counts {
    let mut c = Counts::default();
    let lines = for_each_line::<()>(chunk, |_, line| {
        match keyword(line).0 {
            b"v" => c.v += 1,
            b"vn" => c.vn += 1,
            b"f" => c.f += 1,
            _ => {}
        }
        Ok(())
    });
    c.lines = lines.unwrap_or_default();
    c
}

/// Parses one chunk, writing its `v` and `vn` into `positions` and `normals` (sized by
/// the counting pass) and returning its triangles.
fn parse_chunk(
    chunk: &[u8],
    before: &Counts,
    faces: usize,
    totals: &Totals,
    positions: &mut [Vec3],
    normals: &mut [Vec3],
) -> std::result::Result<ChunkOut, ChunkError> {
    let (mut nv, mut nvn) = (0usize, 0usize);
    let mut out = ChunkOut {
        tris: Vec::with_capacity(faces),
        tri_vn: Vec::new(),
        corners_with_vn: 0,
        corners_without_vn: 0,
    };
    let mut corners: Vec<(u32, Option<u32>)> = Vec::with_capacity(8);
    for_each_line(chunk, |index, line| {
        let line_no = before.lines + index + 1;
        let err = |message: String| ChunkError::Line {
            line: line_no,
            message,
        };
        let (kw, rest) = keyword(line);
        match kw {
            b"v" | b"vn" => {
                let mut xyz = [0.0f64; 3];
                let mut toks = tokens(rest);
                for (k, slot) in xyz.iter_mut().enumerate() {
                    let tok = toks.next().ok_or_else(|| {
                        err(format!(
                            "`{}` needs 3 coordinates, found {k}",
                            String::from_utf8_lossy(kw)
                        ))
                    })?;
                    *slot = parse_f64(tok).ok_or_else(|| {
                        err(format!(
                            "cannot read the coordinate {:?}",
                            String::from_utf8_lossy(tok)
                        ))
                    })?;
                }
                let p = Vec3::new(xyz[0], xyz[1], xyz[2]);
                // The counting pass saw the same statements, so the slots exist.
                let (slots, next) = if kw == b"v" {
                    (&mut *positions, &mut nv)
                } else {
                    (&mut *normals, &mut nvn)
                };
                if let Some(slot) = slots.get_mut(*next) {
                    *slot = p;
                }
                *next += 1;
            }
            b"f" => {
                corners.clear();
                let v_defined = before.v + nv;
                let vn_defined = before.vn + nvn;
                for tok in tokens(rest) {
                    let mut parts = tok.split(|&b| b == b'/');
                    let v_tok = parts.next().unwrap_or_default();
                    let v = match resolve(v_tok, v_defined).map_err(&err)? {
                        v if v < totals.v as u64 => v as u32,
                        index => {
                            return Err(ChunkError::Index {
                                local_tri: out.tris.len(),
                                index,
                            });
                        }
                    };
                    let _texcoord = parts.next();
                    let vn = match parts.next().filter(|p| !p.is_empty()) {
                        None => None,
                        Some(n_tok) => match resolve(n_tok, vn_defined).map_err(&err)? {
                            n if n < totals.vn as u64 => Some(n as u32),
                            n => {
                                return Err(err(format!(
                                    "normal index {} is out of range: the file has {} normals",
                                    n + 1,
                                    totals.vn
                                )));
                            }
                        },
                    };
                    corners.push((v, vn));
                }
                if corners.len() < 3 {
                    return Err(err(format!(
                        "a face needs at least 3 vertices, found {}",
                        corners.len()
                    )));
                }
                let with = corners.iter().filter(|c| c.1.is_some()).count();
                out.corners_with_vn += with;
                out.corners_without_vn += corners.len() - with;
                let (v0, n0) = corners[0];
                for w in corners[1..].windows(2) {
                    let [(v1, n1), (v2, n2)] = [w[0], w[1]];
                    out.tris.push([v0, v1, v2]);
                    if with == corners.len() {
                        out.tri_vn
                            .push([n0.unwrap_or(0), n1.unwrap_or(0), n2.unwrap_or(0)]);
                    }
                }
            }
            kw if kw.is_empty() || kw[0] == b'#' => {}
            kw if kw
                .iter()
                .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.')) => {}
            kw => {
                return Err(err(format!(
                    "not an OBJ statement: {:?}",
                    String::from_utf8_lossy(&kw[..kw.len().min(16)])
                )));
            }
        }
        Ok(())
    })?;
    Ok(out)
}

/// A coordinate: any decimal form Rust reads (`1`, `-.5`, `1e-3`, `nan`, `inf`).
fn parse_f64(tok: &[u8]) -> Option<f64> {
    std::str::from_utf8(tok).ok()?.parse().ok()
}

/// Resolves an OBJ index (1-based, or negative relative to the `defined` entries so
/// far) to a 0-based one. Index 0, a sign without digits, a non-digit, an overflow or
/// a relative index before the first entry is an error message.
fn resolve(tok: &[u8], defined: usize) -> std::result::Result<u64, String> {
    let (negative, digits) = match tok.first() {
        Some(b'-') => (true, &tok[1..]),
        Some(b'+') => (false, &tok[1..]),
        _ => (false, tok),
    };
    let bad = || format!("cannot read the index {:?}", String::from_utf8_lossy(tok));
    if digits.is_empty() {
        return Err(bad());
    }
    if !digits.iter().all(u8::is_ascii_digit) {
        return Err(bad());
    }
    // Up to 19 digits cannot overflow a u64; longer runs are checked.
    let value = if digits.len() <= 19 {
        digits
            .iter()
            .fold(0u64, |v, &d| v * 10 + u64::from(d - b'0'))
    } else {
        digits
            .iter()
            .try_fold(0u64, |v, &d| {
                v.checked_mul(10)?.checked_add(u64::from(d - b'0'))
            })
            .ok_or_else(bad)?
    };
    match (value, negative) {
        (0, _) => Err("index 0: OBJ indices start at 1".to_string()),
        (v, false) => Ok(v - 1),
        (v, true) => (defined as u64).checked_sub(v).ok_or_else(|| {
            format!("relative index -{v} reaches before the first entry ({defined} defined so far)")
        }),
    }
}

/// Writes a mesh as OBJ text: `v` lines with full `f64` precision (Rust's shortest
/// round-tripping decimal, so reading the text back gives the same bits), `vn` lines
/// when the mesh has file normals (one per vertex, or one per corner), and 1-based
/// `f` lines.
///
/// ```
/// use lensfit::mesh::{load_bytes, write_obj, Format, Mesh};
/// use lensfit::math::Vec3;
/// let m = Mesh::new(
///     vec![Vec3::new(0.1, 0.0, 0.0), Vec3::new(1.0, 1e-300, 0.0), Vec3::new(0.0, 1.0, 0.0)],
///     vec![[0, 1, 2]],
/// ).unwrap();
/// let back = load_bytes(write_obj(&m).as_bytes(), Format::Obj).unwrap();
/// assert_eq!(back.positions(), m.positions());
/// assert_eq!(back.triangles(), m.triangles());
/// ```
pub fn write_obj(mesh: &Mesh) -> String {
    const CHUNK: usize = 32 * 1024;
    let positions: Vec<String> = mesh
        .positions()
        .par_chunks(CHUNK)
        .map(|ps| {
            let mut s = String::with_capacity(ps.len() * 64);
            for p in ps {
                let _ = writeln!(s, "v {} {} {}", p.x, p.y, p.z);
            }
            s
        })
        .collect();
    let vn = |s: &mut String, n: &Vec3| {
        let _ = writeln!(s, "vn {} {} {}", n.x, n.y, n.z);
    };
    let normals: Vec<String> = if let Some(ns) = mesh.normals() {
        ns.par_chunks(CHUNK)
            .map(|ns| {
                let mut s = String::with_capacity(ns.len() * 64);
                ns.iter().for_each(|n| vn(&mut s, n));
                s
            })
            .collect()
    } else if let Some(cs) = mesh.corner_normals() {
        cs.par_chunks(CHUNK)
            .map(|cs| {
                let mut s = String::with_capacity(cs.len() * 192);
                cs.iter().flatten().for_each(|n| vn(&mut s, n));
                s
            })
            .collect()
    } else {
        Vec::new()
    };
    let per_vertex = mesh.normals().is_some();
    let per_corner = mesh.corner_normals().is_some();
    let faces: Vec<String> = mesh
        .triangles()
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(chunk, ts)| {
            let mut s = String::with_capacity(ts.len() * 40);
            for (k, t) in ts.iter().enumerate() {
                let [a, b, c] = t.map(|i| u64::from(i) + 1);
                let _ = if per_vertex {
                    writeln!(s, "f {a}//{a} {b}//{b} {c}//{c}")
                } else if per_corner {
                    let n = ((chunk * CHUNK + k) * 3) as u64 + 1;
                    writeln!(s, "f {a}//{} {b}//{} {c}//{}", n, n + 1, n + 2)
                } else {
                    writeln!(s, "f {a} {b} {c}")
                };
            }
            s
        })
        .collect();
    let len = positions
        .iter()
        .chain(&normals)
        .chain(&faces)
        .map(String::len)
        .sum();
    let mut out = String::with_capacity(len);
    for s in positions.iter().chain(&normals).chain(&faces) {
        out.push_str(s);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_end_at_lines_and_skip_continuations() {
        let text = b"v 1 2 \\\n3\nv 4 5 6\nf 1 2 3\n";
        for target in 1..text.len() + 2 {
            let ranges = split_chunks(text, target);
            assert_eq!(ranges.first().map(|r| r.0), Some(0));
            assert_eq!(ranges.last().map(|r| r.1), Some(text.len()));
            for w in ranges.windows(2) {
                assert_eq!(w[0].1, w[1].0);
            }
            for &(_, e) in &ranges {
                assert!(e == text.len() || text[e - 1] == b'\n');
                // Never right after the continued first line.
                assert_ne!(e, 8, "target {target}");
            }
        }
    }

    #[test]
    fn continuation_lines_join_and_count() {
        let mut seen = Vec::new();
        let n = for_each_line::<()>(b"a \\\r\nb\\\nc\nd", |i, l| {
            seen.push((i, l.to_vec()));
            Ok(())
        })
        .unwrap();
        assert_eq!(n, 4);
        assert_eq!(seen, vec![(0, b"a  b c".to_vec()), (3, b"d".to_vec())]);
    }

    #[test]
    fn indices_resolve_absolute_and_relative() {
        assert_eq!(resolve(b"1", 0), Ok(0));
        assert_eq!(resolve(b"+7", 0), Ok(6));
        assert_eq!(resolve(b"-1", 5), Ok(4));
        assert_eq!(resolve(b"-5", 5), Ok(0));
        assert!(resolve(b"-6", 5).is_err());
        assert!(resolve(b"0", 5).is_err());
        assert!(resolve(b"-", 5).is_err());
        assert!(resolve(b"1x", 5).is_err());
        assert!(resolve(b"99999999999999999999999", 5).is_err());
    }

    #[test]
    fn parallel_chunks_match_one_chunk() {
        // Relative indices across chunk boundaries resolve the same as in one piece.
        let mut text = String::new();
        for i in 0..3000 {
            let x = f64::from(i) * 0.001;
            text.push_str(&format!(
                "v {x} {} 0\nv {x} 0 1\nv 0 {x} 2\nf -3 -2 -1\n",
                x * x
            ));
        }
        let bytes = text.as_bytes();
        let one = parse_whole(bytes, usize::MAX);
        let many = parse_whole(bytes, 100);
        assert_eq!(one.0, many.0);
        assert_eq!(one.1, many.1);
        assert_eq!(one.1.len(), 3000);
        assert_eq!(one.1[2999], [8997, 8998, 8999]);
    }

    fn parse_whole(bytes: &[u8], target: usize) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let ranges = split_chunks(bytes, target);
        let chunks: Vec<&[u8]> = ranges.iter().map(|&(s, e)| &bytes[s..e]).collect();
        let counts: Vec<Counts> = chunks.iter().map(|c| count_chunk(c)).collect();
        let mut before = Counts::default();
        let total_v: usize = counts.iter().map(|c| c.v).sum();
        let totals = Totals { v: total_v, vn: 0 };
        let (mut ps, mut ts) = (Vec::new(), Vec::new());
        for (chunk, c) in chunks.iter().zip(&counts) {
            let mut p = vec![Vec3::zeros(); c.v];
            let out = match parse_chunk(chunk, &before, c.f, &totals, &mut p, &mut []) {
                Ok(out) => out,
                Err(_) => panic!("chunk failed to parse"),
            };
            ps.extend(p);
            ts.extend(out.tris);
            before.lines += c.lines;
            before.v += c.v;
        }
        (ps, ts)
    }
}
