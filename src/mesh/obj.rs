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
//!
//! Why this parser and not `tobj` (which stays the tests' independent reference), and
//! what makes it fast without giving up exactness: `docs/obj.md` in the repository.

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

/// Chunks smaller than this are not worth a task. Above it, 16 chunks a thread: the
/// last chunks to finish (floats parse slower than indices) leave little idle time.
const MIN_CHUNK: usize = 64 * 1024;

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
    let (chunks, counts) = count_chunks(bytes);
    let (before, total) = prefix_sums(&counts);
    limits.check_vertices(total.v as u64)?;
    // Each face line gives at least one triangle: a first, cheap bound.
    limits.check_triangles(total.f as u64)?;

    let mut positions = vec![Vec3::zeros(); total.v];
    let mut normals = vec![Vec3::zeros(); total.vn];
    let mut triangles = vec![[0u32; 3]; total.f];
    let totals = Totals {
        v: total.v,
        vn: total.vn,
    };
    let targets = targets(&counts, &mut positions, &mut normals, &mut triangles);
    let outs: Vec<_> = chunks
        .par_iter()
        .zip(targets.into_par_iter())
        .zip(before.par_iter())
        .map(|((chunk, out), before)| parse_chunk(chunk, before, &totals, out))
        .collect();
    let (mut parsed, tri_count) = first_error(outs, total.v)?;
    limits.check_triangles(tri_count as u64)?;
    let triangles = join_triangles(triangles, &mut parsed, &counts, tri_count);
    with_normals(positions, triangles, normals, parsed)
}

/// The file cut at line boundaries into chunks for the threads, and each chunk's
/// counts (the counting pass, in parallel).
fn count_chunks(bytes: &[u8]) -> (Vec<Chunk<'_>>, Vec<Counts>) {
    let threads = rayon::current_num_threads().max(1);
    let target = (bytes.len() / (threads * 16)).max(MIN_CHUNK);
    split_chunks(bytes, target)
        .par_iter()
        .map(|&(s, e)| count_chunk(&bytes[s..e]))
        .unzip()
}

/// What comes before each chunk (lines and statements of all earlier chunks), and the
/// whole file's counts.
fn prefix_sums(counts: &[Counts]) -> (Vec<Counts>, Counts) {
    let mut before = Vec::with_capacity(counts.len());
    let mut total = Counts::default();
    for c in counts {
        before.push(total);
        total.lines += c.lines;
        total.v += c.v;
        total.vn += c.vn;
        total.f += c.f;
    }
    (before, total)
}

/// Every chunk's share of the final buffers (sized by the counting pass): each writes
/// its `v` and `vn`, and the first triangle of each of its `f` lines, straight into
/// them; only the further triangles of n-gons go elsewhere.
fn targets<'a>(
    counts: &[Counts],
    positions: &'a mut [Vec3],
    normals: &'a mut [Vec3],
    triangles: &'a mut [[u32; 3]],
) -> Vec<Targets<'a>> {
    let mut targets = Vec::with_capacity(counts.len());
    let (mut p_rest, mut n_rest, mut t_rest) = (positions, normals, triangles);
    for c in counts {
        let (p, p_tail) = p_rest.split_at_mut(c.v);
        let (n, n_tail) = n_rest.split_at_mut(c.vn);
        let (t, t_tail) = t_rest.split_at_mut(c.f);
        targets.push(Targets {
            positions: p,
            normals: n,
            triangles: t,
        });
        (p_rest, n_rest, t_rest) = (p_tail, n_tail, t_tail);
    }
    targets
}

/// The chunks' results in order, or the error of the first chunk that failed (a
/// vertex index past the end named by its triangle in the whole file); with them, the
/// number of triangles made.
fn first_error(
    outs: Vec<std::result::Result<ChunkOut, ChunkError>>,
    vertex_count: usize,
) -> Result<(Vec<ChunkOut>, usize)> {
    let mut tri_base = 0usize;
    let mut parsed = Vec::with_capacity(outs.len());
    for out in outs {
        match out {
            Ok(out) => {
                tri_base += out.tris;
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
                    count: vertex_count,
                });
            }
        }
    }
    Ok((parsed, tri_base))
}

/// All `tri_count` triangles in file order: `triangles` as the chunks filled it, unless
/// some chunk had n-gons (or, defensively, fewer triangles than `f` lines): then the
/// chunks' pieces are joined in order.
fn join_triangles(
    triangles: Vec<[u32; 3]>,
    parsed: &mut [ChunkOut],
    counts: &[Counts],
    tri_count: usize,
) -> Vec<[u32; 3]> {
    let in_place = parsed
        .iter()
        .zip(counts)
        .all(|(out, c)| out.tris == c.f && out.extra.is_empty());
    if in_place {
        return triangles;
    }
    let mut joined = Vec::with_capacity(tri_count);
    let mut offset = 0;
    for (out, c) in parsed.iter_mut().zip(counts) {
        joined.extend_from_slice(&triangles[offset..offset + out.tris.min(c.f)]);
        joined.append(&mut out.extra);
        offset += c.f;
    }
    joined
}

/// The mesh, with the normals the module doc describes: per vertex or per corner from
/// the faces' `vn` indices when every corner names one, per vertex when there is one
/// `vn` per `v` and no face names any, else none.
fn with_normals(
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    normals: Vec<Vec3>,
    parsed: Vec<ChunkOut>,
) -> Result<Mesh> {
    let with_vn: usize = parsed.iter().map(|c| c.corners_with_vn).sum();
    let without_vn: usize = parsed.iter().map(|c| c.corners_without_vn).sum();
    if with_vn > 0 && without_vn == 0 {
        let mut tri_vn = Vec::with_capacity(triangles.len());
        for c in parsed {
            tri_vn.extend_from_slice(&c.tri_vn);
        }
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

/// A piece of the file that ends at a line boundary.
#[derive(Clone, Copy, Debug)]
struct Chunk<'a> {
    text: &'a [u8],
    /// No line of the piece ends in `\` (is continued onto the next), so its lines can
    /// be read in place, one physical line each.
    plain: bool,
}

/// Line and statement counts of one chunk (or, summed, of everything before a chunk).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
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

/// A chunk's share of the final buffers, sized by the counting pass.
struct Targets<'a> {
    positions: &'a mut [Vec3],
    normals: &'a mut [Vec3],
    /// One slot per `f` line: each gives at least one triangle.
    triangles: &'a mut [[u32; 3]],
}

struct ChunkOut {
    /// Triangles the chunk made, in order: the first `min(tris, f lines)` in its slots
    /// of the final buffer, the rest in `extra`.
    tris: usize,
    extra: Vec<[u32; 3]>,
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

/// Calls `f(i)` for the position `i` of every `\n` in `text`, in order: eight bytes at
/// a time, with an exact per-byte zero test (no borrow between bytes, so no false hits).
fn for_each_newline(text: &[u8], mut f: impl FnMut(usize)) {
    const LOW7: u64 = 0x7F7F_7F7F_7F7F_7F7F;
    const NEWLINES: u64 = 0x0A0A_0A0A_0A0A_0A0A;
    let mut words = text.chunks_exact(8);
    let mut base = 0;
    for word in &mut words {
        let mut bytes = [0u8; 8];
        bytes.copy_from_slice(word);
        let x = u64::from_le_bytes(bytes) ^ NEWLINES;
        // The high bit of each byte is set exactly where that byte of `x` is zero.
        let mut hits = !(((x & LOW7) + LOW7) | x | LOW7);
        while hits != 0 {
            f(base + (hits.trailing_zeros() / 8) as usize);
            hits &= hits - 1;
        }
        base += 8;
    }
    for (k, &b) in words.remainder().iter().enumerate() {
        if b == b'\n' {
            f(base + k);
        }
    }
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

/// The statements the counting pass tells apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Statement {
    Vertex,
    Normal,
    Face,
    Other,
}

impl Statement {
    fn of_keyword(kw: &[u8]) -> Statement {
        match kw {
            b"v" => Statement::Vertex,
            b"vn" => Statement::Normal,
            b"f" => Statement::Face,
            _ => Statement::Other,
        }
    }

    /// The statement of a physical line (without its `\n`, not continued): what
    /// [`keyword`] of the line without its `\r` says, read from the first bytes.
    fn of_line(line: &[u8]) -> Statement {
        let ends = |rest: &[u8]| rest.first().is_none_or(|&b| is_space(b));
        match line {
            [b'v', b'n', rest @ ..] if ends(rest) => Statement::Normal,
            [b'v', rest @ ..] if ends(rest) => Statement::Vertex,
            [b'f', rest @ ..] if ends(rest) => Statement::Face,
            [b, ..] if is_space(*b) => Statement::of_keyword(keyword(strip_cr(line)).0),
            _ => Statement::Other,
        }
    }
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

/// Counts the lines and the `v`, `vn` and `f` statements of a piece of the file, and
/// tells whether any of its lines is continued (then the lines are joined as
/// [`for_each_line`] joins them).
fn count_chunk(text: &[u8]) -> (Chunk<'_>, Counts) {
    if let Some(c) = count_plain(text) {
        return (Chunk { text, plain: true }, c);
    }
    let mut c = Counts::default();
    let lines = for_each_line::<()>(text, |_, line| {
        match Statement::of_line(line) {
            Statement::Vertex => c.v += 1,
            Statement::Normal => c.vn += 1,
            Statement::Face => c.f += 1,
            Statement::Other => {}
        }
        Ok(())
    });
    c.lines = lines.unwrap_or_default();
    (Chunk { text, plain: false }, c)
}

/// The counts of a piece none of whose lines is continued, line by line in place;
/// `None` as soon as a line ends in `\` (before an optional `\r`).
fn count_plain(text: &[u8]) -> Option<Counts> {
    let mut tally = [0usize; 4];
    let mut start = 0;
    let mut continued = false;
    for_each_newline(text, |nl| {
        let line = &text[start..nl];
        continued |= ends_with_continuation(line);
        tally[Statement::of_line(line) as usize] += 1;
        start = nl + 1;
    });
    let mut lines = tally.iter().sum();
    if start < text.len() {
        let line = &text[start..];
        continued |= ends_with_continuation(line);
        tally[Statement::of_line(line) as usize] += 1;
        lines += 1;
    }
    (!continued).then_some(Counts {
        lines,
        v: tally[Statement::Vertex as usize],
        vn: tally[Statement::Normal as usize],
        f: tally[Statement::Face as usize],
    })
}

/// Parses one chunk, writing its `v` and `vn` into the slots the counting pass sized,
/// and its triangles into its triangle slots (the further triangles of n-gons into
/// [`ChunkOut::extra`]).
fn parse_chunk(
    chunk: &Chunk<'_>,
    before: &Counts,
    totals: &Totals,
    out: Targets<'_>,
) -> std::result::Result<ChunkOut, ChunkError> {
    let mut p = ChunkParser {
        before,
        totals,
        out,
        nv: 0,
        nvn: 0,
        tris: 0,
        extra: Vec::new(),
        tri_vn: Vec::new(),
        corners_with_vn: 0,
        corners_without_vn: 0,
        corners: Vec::with_capacity(8),
    };
    if chunk.plain {
        p.plain(chunk.text)?;
    } else {
        for_each_line(chunk.text, |index, line| p.line(index, line))?;
    }
    Ok(ChunkOut {
        tris: p.tris,
        extra: p.extra,
        tri_vn: p.tri_vn,
        corners_with_vn: p.corners_with_vn,
        corners_without_vn: p.corners_without_vn,
    })
}

/// Which buffer a `v`-like statement fills.
#[derive(Clone, Copy)]
enum Coords {
    Position,
    Normal,
}

/// The state of one chunk's parse.
struct ChunkParser<'a> {
    before: &'a Counts,
    totals: &'a Totals,
    out: Targets<'a>,
    /// `v` and `vn` statements read so far.
    nv: usize,
    nvn: usize,
    /// Triangles made so far.
    tris: usize,
    extra: Vec<[u32; 3]>,
    tri_vn: Vec<[u32; 3]>,
    corners_with_vn: usize,
    corners_without_vn: usize,
    corners: Vec<(u32, Option<u32>)>,
}

impl ChunkParser<'_> {
    /// Reads a chunk without continuation lines: `v`, `vn` and `f` lines in their
    /// common forms straight from the bytes, every other line (and any line those
    /// readers do not fully accept) through [`ChunkParser::line`], so that both give
    /// the same result.
    fn plain(&mut self, text: &[u8]) -> std::result::Result<(), ChunkError> {
        let mut pos = 0;
        let mut index = 0;
        while let Some(rest) = text.get(pos..).filter(|r| !r.is_empty()) {
            let fast = match rest {
                [b'v', b, ..] if is_space(*b) => self.fast_coords(text, pos + 2, Coords::Position),
                [b'v', b'n', b, ..] if is_space(*b) => {
                    self.fast_coords(text, pos + 3, Coords::Normal)
                }
                [b'f', b, ..] if is_space(*b) => self.fast_face(text, pos + 2),
                _ => None,
            };
            pos = match fast {
                Some(next) => next,
                None => {
                    let end = memchr::memchr(b'\n', rest).map_or(text.len(), |i| pos + i);
                    self.line(index, strip_cr(&text[pos..end]))?;
                    end + 1
                }
            };
            index += 1;
        }
        Ok(())
    }

    fn store(&mut self, which: Coords, p: Vec3) {
        // The counting pass saw the same statements, so the slots exist.
        let (slots, next) = match which {
            Coords::Position => (&mut *self.out.positions, &mut self.nv),
            Coords::Normal => (&mut *self.out.normals, &mut self.nvn),
        };
        if let Some(slot) = slots.get_mut(*next) {
            *slot = p;
        }
        *next += 1;
    }

    fn push_triangle(&mut self, t: [u32; 3]) {
        match self.out.triangles.get_mut(self.tris) {
            Some(slot) => *slot = t,
            None => self.extra.push(t),
        }
        self.tris += 1;
    }

    /// The triangles of the face in `self.corners` (at least 3): a fan `(0, i, i+1)`.
    fn emit_face(&mut self) {
        let n = self.corners.len();
        let with = self.corners.iter().filter(|c| c.1.is_some()).count();
        self.corners_with_vn += with;
        self.corners_without_vn += n - with;
        let (v0, n0) = self.corners[0];
        for i in 1..n - 1 {
            let [(v1, n1), (v2, n2)] = [self.corners[i], self.corners[i + 1]];
            self.push_triangle([v0, v1, v2]);
            if with == n {
                self.tri_vn
                    .push([n0.unwrap_or(0), n1.unwrap_or(0), n2.unwrap_or(0)]);
            }
        }
    }

    /// Three coordinates from `pos` to the end of the line; the position after the
    /// line, or `None` to leave the line to [`ChunkParser::line`].
    #[inline]
    fn fast_coords(&mut self, text: &[u8], pos: usize, which: Coords) -> Option<usize> {
        let mut xyz = [0.0f64; 3];
        let mut p = pos;
        for slot in &mut xyz {
            p = skip_spaces(text, p);
            let (value, end) = scan_f64(text, p)?;
            *slot = value;
            p = end;
        }
        // Anything after the third coordinate is ignored, as `line` ignores it.
        let next = match text.get(p) {
            None => p,
            Some(b'\n') => p + 1,
            Some(_) => memchr::memchr(b'\n', &text[p..]).map_or(text.len(), |i| p + i + 1),
        };
        self.store(which, Vec3::new(xyz[0], xyz[1], xyz[2]));
        Some(next)
    }

    /// A face whose corners are `v`, `v/t`, `v/t/n` or `v//n` with plain decimal
    /// indices (relative ones too) that are all in range; the position after the
    /// line, or `None` to leave the line to [`ChunkParser::line`].
    #[inline]
    fn fast_face(&mut self, text: &[u8], pos: usize) -> Option<usize> {
        self.corners.clear();
        let v_defined = self.before.v + self.nv;
        let vn_defined = self.before.vn + self.nvn;
        let mut p = pos;
        let next = loop {
            p = skip_spaces(text, p);
            match text.get(p) {
                None => break p,
                Some(b'\n') => break p + 1,
                _ => {}
            }
            let (v, end) = scan_index(text, p, v_defined, self.totals.v)?;
            p = end;
            let mut vn = None;
            if text.get(p) == Some(&b'/') {
                // The texture index is not read (as in `line`): skip to the next part.
                p += 1;
                while let Some(&b) = text.get(p) {
                    if b == b'/' || b == b'\n' || is_space(b) {
                        break;
                    }
                    p += 1;
                }
                if text.get(p) == Some(&b'/') {
                    p += 1;
                    if text.get(p).is_some_and(|&b| b != b'\n' && !is_space(b)) {
                        let (n, end) = scan_index(text, p, vn_defined, self.totals.vn)?;
                        vn = Some(n);
                        p = end;
                    }
                }
            }
            // A corner ends at a space or the line's end (a fourth part goes to `line`).
            if text.get(p).is_some_and(|&b| b != b'\n' && !is_space(b)) {
                return None;
            }
            self.corners.push((v, vn));
        };
        if self.corners.len() < 3 {
            return None;
        }
        self.emit_face();
        Some(next)
    }

    /// Any logical line (continuations joined), with full error reporting.
    fn line(&mut self, index: usize, line: &[u8]) -> std::result::Result<(), ChunkError> {
        let line_no = self.before.lines + index + 1;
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
                let which = if kw == b"v" {
                    Coords::Position
                } else {
                    Coords::Normal
                };
                self.store(which, Vec3::new(xyz[0], xyz[1], xyz[2]));
            }
            b"f" => {
                self.corners.clear();
                let v_defined = self.before.v + self.nv;
                let vn_defined = self.before.vn + self.nvn;
                for tok in tokens(rest) {
                    let mut parts = tok.split(|&b| b == b'/');
                    let v_tok = parts.next().unwrap_or_default();
                    let v = match resolve(v_tok, v_defined).map_err(&err)? {
                        v if v < self.totals.v as u64 => v as u32,
                        index => {
                            return Err(ChunkError::Index {
                                local_tri: self.tris,
                                index,
                            });
                        }
                    };
                    let _texcoord = parts.next();
                    let vn = match parts.next().filter(|p| !p.is_empty()) {
                        None => None,
                        Some(n_tok) => match resolve(n_tok, vn_defined).map_err(&err)? {
                            n if n < self.totals.vn as u64 => Some(n as u32),
                            n => {
                                return Err(err(format!(
                                    "normal index {} is out of range: the file has {} normals",
                                    n + 1,
                                    self.totals.vn
                                )));
                            }
                        },
                    };
                    self.corners.push((v, vn));
                }
                if self.corners.len() < 3 {
                    return Err(err(format!(
                        "a face needs at least 3 vertices, found {}",
                        self.corners.len()
                    )));
                }
                self.emit_face();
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
    }
}

/// The first position at or after `p` that is not a space or tab (`\n` is not a space).
#[inline]
fn skip_spaces(text: &[u8], mut p: usize) -> usize {
    while text.get(p).is_some_and(|&b| is_space(b)) {
        p += 1;
    }
    p
}

/// A vertex or normal index at `p`: `-`? and up to 19 decimal digits, followed by `/`,
/// a space, a line end or the end of the text, resolved as [`resolve`] does (relative to
/// `defined` entries so far) and below `count`. `None` for anything else, including
/// every case [`resolve`] reports as an error.
#[inline]
fn scan_index(text: &[u8], mut p: usize, defined: usize, count: usize) -> Option<(u32, usize)> {
    let negative = text.get(p) == Some(&b'-');
    p += usize::from(negative);
    let mut value = 0u64;
    let (digits, end) = digit_run(text, p, &mut value);
    p = end;
    // Up to 19 digits cannot overflow a u64; longer runs go to `resolve`.
    if digits == 0 || digits > 19 || value == 0 {
        return None;
    }
    if text
        .get(p)
        .is_some_and(|&b| b != b'/' && b != b'\n' && !is_space(b))
    {
        return None;
    }
    let index = if negative {
        (defined as u64).checked_sub(value)?
    } else {
        value - 1
    };
    (index < count as u64).then_some((index as u32, p))
}

/// A coordinate: any decimal form Rust reads (`1`, `-.5`, `1e-3`, `nan`, `inf`), with
/// exactly the value `str::parse::<f64>` gives.
fn parse_f64(tok: &[u8]) -> Option<f64> {
    match scan_f64(tok, 0) {
        Some((value, end)) if end == tok.len() => Some(value),
        _ => std::str::from_utf8(tok).ok()?.parse().ok(),
    }
}

/// A decimal number starting at `p` and followed by a space, a line end or the end of
/// the text, read by `fast_float2` (correctly rounded, as `str::parse::<f64>` rounds
/// it): its value and the position after it. `None` when the bytes are not such a
/// number (a number glued to other bytes, ...): the caller then reads the token the
/// general way.
#[inline]
fn scan_f64(text: &[u8], p: usize) -> Option<(f64, usize)> {
    let (value, len) = fast_float2::parse_partial::<f64, _>(text.get(p..)?).ok()?;
    let end = p + len;
    if text.get(end).is_some_and(|&b| b != b'\n' && !is_space(b)) {
        return None;
    }
    Some((value, end))
}

/// Reads the decimal digits from `p` on into `w` (`w = 10·w + d` for each, wrapping):
/// their number and the position after them. Up to eight digits a step.
#[inline]
fn digit_run(text: &[u8], mut p: usize, w: &mut u64) -> (usize, usize) {
    let start = p;
    while let Some(eight) = text.get(p..p + 8) {
        let mut bytes = [0u8; 8];
        bytes.copy_from_slice(eight);
        let v = u64::from_le_bytes(bytes);
        let n = digit_count(v);
        if n == 0 {
            return (p - start, p);
        }
        *w = w
            .wrapping_mul(POW10_U64[n])
            .wrapping_add(leading_digits(v, n));
        p += n;
        if n < 8 {
            return (p - start, p);
        }
    }
    while let Some(&b) = text.get(p) {
        let d = b.wrapping_sub(b'0');
        if d > 9 {
            break;
        }
        *w = w.wrapping_mul(10).wrapping_add(u64::from(d));
        p += 1;
    }
    (p - start, p)
}

/// `10^n` for `n = 0..=8`.
const POW10_U64: [u64; 9] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
];

/// Each byte `0x30` (ASCII `0`).
const ASCII_ZEROS: u64 = 0x3030_3030_3030_3030;

/// How many of the eight bytes of `v` (the first in the lowest byte) are ASCII digits
/// before the first that is not.
#[inline]
fn digit_count(v: u64) -> usize {
    const HIGH: u64 = 0xF0F0_F0F0_F0F0_F0F0;
    // A digit byte (0x30..=0x39) has the high nibble 3, and adding 6 keeps it 3. A carry
    // out of a non-digit byte can spoil the test of the bytes after it, never before.
    let bad =
        ((v & HIGH) ^ ASCII_ZEROS) | ((v.wrapping_add(0x0606_0606_0606_0606) & HIGH) ^ ASCII_ZEROS);
    (bad.trailing_zeros() / 8) as usize
}

/// The value of the first `n` (1 to 8) bytes of `v`, ASCII digits.
#[inline]
fn leading_digits(v: u64, n: usize) -> u64 {
    if n >= 8 {
        return eight_digits(v);
    }
    // The digits move to the end of an eight-digit number led by zeros.
    let shift = 8 * (8 - n) as u32;
    eight_digits((v << shift) | (ASCII_ZEROS >> (64 - shift)))
}

/// The value of eight ASCII digits (the first in the lowest byte), by three
/// multiplications that combine pairs, then quadruples.
#[inline]
fn eight_digits(v: u64) -> u64 {
    const MASK: u64 = 0x0000_00FF_0000_00FF;
    const MUL1: u64 = 100 + (1_000_000 << 32);
    const MUL2: u64 = 1 + (10_000 << 32);
    let v = v - ASCII_ZEROS;
    let v = v.wrapping_mul(10) + (v >> 8);
    ((v & MASK).wrapping_mul(MUL1)).wrapping_add(((v >> 16) & MASK).wrapping_mul(MUL2)) >> 32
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
mod tests;
