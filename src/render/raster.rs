//! The z-buffer rasterizer: triangles of every object, perspective-correct, parallel over
//! tiles.
//!
//! Owns: [`Geometry`] (all triangles of a frame with their object id, lens domain id and
//! per-corner shading normals), near-plane clipping, triangle setup, binning of triangles
//! to square tiles, and the per-tile z-buffer. For every sample of every pixel it hands the
//! nearest surface — a [`Fragment`]: triangle, object, lens domain, perspective-correct
//! barycentrics, camera depth and the interpolated shading normal — or `None`, to a caller's
//! shading closure, which accumulates into the caller's pixel type. Tiles are processed in
//! parallel bands with rayon; each band owns its slice of the output, so no locks and no
//! per-pixel allocation.
//!
//! Conventions: screen coordinates in pixels from the film's top-left corner (those of
//! [`Camera::project`]); sample `s` of pixel `(x, y)` lies at `(x + ox_s, y + oy_s)`; depth
//! is the camera-space distance along [`Camera::forward`]; 1/depth is interpolated linearly
//! on the screen (perspective-correct), the nearer surface wins and exact ties keep the
//! triangle met first (deterministic). Pixels on a shared edge belong to exactly one of the
//! two triangles (top-left rule).

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::render::camera::Camera;

mod geometry;

pub use geometry::{Closure, Geometry};

/// The nearest surface at one sample. Its entry point and normals are derived on demand
/// from the barycentrics ([`Geometry::entry_point`], [`Geometry::shading_normal`],
/// [`Geometry::face_normal`]), so models that need only the object and lens domain pay
/// nothing for them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fragment {
    /// Triangle index in the [`Geometry`].
    pub triangle: u32,
    /// Object id given to [`Geometry::add`].
    pub object: u32,
    /// Lens domain id of the triangle.
    pub domain: u32,
    /// Perspective-correct barycentrics over the triangle's corners.
    pub bary: [f32; 3],
    /// Camera-space depth along the view axis.
    pub depth: f64,
}

/// Where a sample lies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelSample {
    /// Pixel column.
    pub x: u32,
    /// Pixel row (0 at the top).
    pub y: u32,
    /// Index into the offsets given to [`rasterize`].
    pub sample: usize,
    /// Film position in pixels from the top-left corner.
    pub film: (f64, f64),
}

/// Rasterizer settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RasterOptions {
    /// Tile edge in pixels.
    pub tile: u32,
    /// Near clipping distance (camera depth); geometry nearer than this is cut away.
    pub near: f64,
    /// An object left out of the frame (the `scene` environment's views leave out the
    /// object they are rendered for).
    pub exclude_object: Option<u32>,
}

impl Default for RasterOptions {
    fn default() -> Self {
        RasterOptions {
            tile: 32,
            near: 1e-6,
            exclude_object: None,
        }
    }
}

/// One edge of a screen triangle, stored canonically so that the two triangles sharing
/// it evaluate exactly negated edge functions (no cracks, no double hits): `a` is the
/// lexicographically smaller endpoint, `d = b − a`, and `sign` (±1) orients the function
/// positive inside this triangle.
#[derive(Clone, Copy)]
struct Edge {
    ax: f64,
    ay: f64,
    dx: f64,
    dy: f64,
    sign: f64,
    /// Top-left rule: whether a sample exactly on the edge belongs to this triangle.
    owns: bool,
}

impl Edge {
    /// The row term `dx·(py − ay)` of the edge function at sample row `py`.
    #[inline(always)]
    fn row(&self, py: f64) -> f64 {
        self.dx * (py - self.ay)
    }

    /// The edge function `sign·(dx·(py − ay) − dy·(px − ax))` at column `px` of the row
    /// whose [`Edge::row`] term is `row`.
    #[inline(always)]
    fn at(&self, row: f64, px: f64) -> f64 {
        self.sign * (row - self.dy * (px - self.ax))
    }
}

/// A triangle after clipping and projection: its screen vertices, kept compact (the
/// edge functions are rebuilt per tile visit, which costs less than storing them for
/// every triangle of a frame). Edge `k` is opposite vertex `k`; its edge function divided
/// by the triangle's doubled area is the barycentric `λ_k`.
struct SetupTri {
    p: [(f64, f64); 3],
    /// `1 / |doubled area|`.
    inv_area: f64,
    /// The sign of the doubled area (the screen winding).
    orient: f64,
    inv_z: [f64; 3],
    bbox: [u32; 4],
    tri: u32,
}

/// For a near-clipped piece, the barycentrics of each screen vertex over the original
/// triangle's corners.
type ClipBary = [[f64; 3]; 3];

impl SetupTri {
    #[inline(always)]
    fn edges(&self) -> [Edge; 3] {
        let p = &self.p;
        [
            make_edge(p[1], p[2], self.orient),
            make_edge(p[2], p[0], self.orient),
            make_edge(p[0], p[1], self.orient),
        ]
    }
}

/// The canonical edge from `u` to `v` of a triangle whose doubled area has sign `orient`.
#[inline(always)]
fn make_edge(u: (f64, f64), v: (f64, f64), orient: f64) -> Edge {
    let (a, b, flip) = if (u.0, u.1) <= (v.0, v.1) {
        (u, v, 1.0)
    } else {
        (v, u, -1.0)
    };
    let sign = flip * orient;
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    // Inward gradient of the edge function: sign·(−dy, dx). Top-left: the interior lies to
    // the right (gradient x > 0), or the edge is horizontal with the interior below.
    let (gx, gy) = (-dy * sign, dx * sign);
    Edge {
        ax: a.0,
        ay: a.1,
        dx,
        dy,
        sign,
        owns: gx > 0.0 || (gx == 0.0 && gy > 0.0),
    }
}

/// Rasterizes `geometry` seen by `camera` at every sample offset of every pixel and calls
/// `shade(&mut out[y·W + x], sample, fragment)` for each, band by band in parallel.
///
/// `offsets` are sub-pixel positions in `[0, 1)²` (see
/// [`crate::render::camera::sample_offsets`]); `out` must hold `width × height` pixels.
pub fn rasterize<P, F>(
    geometry: &Geometry,
    camera: &Camera,
    offsets: &[(f64, f64)],
    options: &RasterOptions,
    out: &mut [P],
    shade: F,
) -> Result<()>
where
    P: Send,
    F: Fn(&mut P, PixelSample, Option<&Fragment>) + Sync,
{
    rasterize_with_progress(geometry, camera, offsets, options, out, shade, &|_| {})
}

/// [`rasterize`], calling `progress(rows)` as each band of `rows` pixel rows completes.
pub fn rasterize_with_progress<P, F>(
    geometry: &Geometry,
    camera: &Camera,
    offsets: &[(f64, f64)],
    options: &RasterOptions,
    out: &mut [P],
    shade: F,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<()>
where
    P: Send,
    F: Fn(&mut P, PixelSample, Option<&Fragment>) + Sync,
{
    rasterize_rows(
        geometry,
        camera,
        offsets,
        options,
        out,
        |span, row, frags| {
            let (ox, oy) = span.offset;
            for (k, (px, f)) in row.iter_mut().zip(frags).enumerate() {
                let x = span.x0 + k as u32;
                let ps = PixelSample {
                    x,
                    y: span.y,
                    sample: span.sample,
                    film: (f64::from(x) + ox, f64::from(span.y) + oy),
                };
                shade(px, ps, f.as_ref());
            }
        },
        progress,
    )
}

/// A run of consecutive pixels of one row, all at the same sample offset: what
/// [`rasterize_rows`] hands its shading closure at once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RowSpan {
    /// Pixel row (0 at the top).
    pub y: u32,
    /// Column of the first pixel of the run.
    pub x0: u32,
    /// Index into the offsets given to [`rasterize_rows`].
    pub sample: usize,
    /// That sample's sub-pixel offset: pixel `x` of the run is sampled at film position
    /// `(x + offset.0, y + offset.1)`.
    pub offset: (f64, f64),
}

/// [`rasterize_with_progress`], shading a run of pixels at a time:
/// `shade_row(span, &mut out[y·W + x0 ..][..n], &fragments[..n])` with the nearest surface
/// of each of the run's `n` pixels at sample `span.sample` (a tile's width at most), so
/// the caller can compute per-sample quantities such as camera rays for the whole run in
/// one vectorisable loop.
pub fn rasterize_rows<P, F>(
    geometry: &Geometry,
    camera: &Camera,
    offsets: &[(f64, f64)],
    options: &RasterOptions,
    out: &mut [P],
    shade_row: F,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<()>
where
    P: Send,
    F: Fn(RowSpan, &mut [P], &[Option<Fragment>]) + Sync,
{
    rasterize_tiles(
        geometry,
        camera,
        offsets,
        options,
        out,
        |tile, mut pixels, frags| {
            for k in 0..tile.height {
                let span = RowSpan {
                    y: tile.y0 + k,
                    x0: tile.x0,
                    sample: tile.sample,
                    offset: tile.offset,
                };
                let w = tile.width as usize;
                let lo = k as usize * w;
                shade_row(span, pixels.row(k), frags.get(lo..lo + w).unwrap_or(&[]));
            }
        },
        progress,
    )
}

/// A tile of pixels, all at the same sample offset: what [`rasterize_tiles`] hands its
/// shading closure at once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TileSpan {
    /// Column of the tile's first pixel.
    pub x0: u32,
    /// Row of the tile's first pixel (0 at the top).
    pub y0: u32,
    /// Pixels per row of the tile (the frame's edge tiles are narrower).
    pub width: u32,
    /// Rows of the tile (the frame's bottom tiles are shorter).
    pub height: u32,
    /// Index into the offsets given to [`rasterize_tiles`].
    pub sample: usize,
    /// That sample's sub-pixel offset: pixel `(x, y)` of the tile is sampled at film
    /// position `(x + offset.0, y + offset.1)`.
    pub offset: (f64, f64),
}

/// The output pixels of one tile, row by row (a view into the frame's band of rows).
pub struct TilePixels<'a, P> {
    band: &'a mut [P],
    stride: usize,
    x0: usize,
    width: usize,
}

impl<P> TilePixels<'_, P> {
    /// Row `k` of the tile (`k` < its height; an empty slice past it).
    #[inline]
    pub fn row(&mut self, k: u32) -> &mut [P] {
        let lo = k as usize * self.stride + self.x0;
        self.band.get_mut(lo..lo + self.width).unwrap_or(&mut [])
    }
}

/// [`rasterize_rows`], shading a tile at a time: `shade_tile(tile, pixels, fragments)`
/// with the nearest surface of each of the tile's pixels at sample `tile.sample`,
/// row-major (`fragments[k·width + i]` is pixel `(x0 + i, y0 + k)`), so the caller can
/// compare neighbouring pixels in both directions (screen-space derivatives).
pub fn rasterize_tiles<P, F>(
    geometry: &Geometry,
    camera: &Camera,
    offsets: &[(f64, f64)],
    options: &RasterOptions,
    out: &mut [P],
    shade_tile: F,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<()>
where
    P: Send,
    F: Fn(TileSpan, TilePixels<'_, P>, &[Option<Fragment>]) + Sync,
{
    let w = camera.width as usize;
    let h = camera.height as usize;
    check_frame(out.len(), w, h, options)?;
    if w == 0 || h == 0 {
        return Ok(());
    }
    let vertices = project_vertices(geometry, camera, options.near);
    let setup = set_up_pieces(geometry, camera, options, &vertices);
    let tile = options.tile as usize;
    let tiles_x = w.div_ceil(tile);
    let tiles_y = h.div_ceil(tile);
    let bins = bin(&setup, tile, tiles_x, tiles_y);
    let frame = TileFrame {
        geometry,
        setup: &setup,
        bins: &bins,
        offsets,
        width: w,
        tile,
        tiles_x,
    };
    out.par_chunks_mut(w * tile)
        .enumerate()
        .for_each(|(ty, band)| {
            let rows = band.len() / w;
            raster_band(&frame, ty, band, &shade_tile);
            progress(rows);
        });
    Ok(())
}

/// `Err` unless `out` holds the `w × h` frame and the options can raster it.
fn check_frame(out: usize, w: usize, h: usize, options: &RasterOptions) -> Result<()> {
    if out != w * h {
        return Err(Error::invalid(
            "raster output",
            format!("{out} pixels for a {w}×{h} frame"),
        ));
    }
    if options.tile == 0 || !(options.near.is_finite() && options.near > 0.0) {
        return Err(Error::invalid("raster options", "tile ≥ 1 and near > 0"));
    }
    Ok(())
}

/// A frame's vertices in camera space, and their screen positions.
struct Projected {
    cam_pos: Vec<Vec3>,
    /// Screen position of each vertex in front of the near plane (NaN behind it), once
    /// per vertex and so bit-identical for every triangle that shares one.
    screen: Vec<(f64, f64)>,
}

fn project_vertices(geometry: &Geometry, camera: &Camera, near: f64) -> Projected {
    let cam_pos: Vec<Vec3> = geometry
        .positions
        .par_iter()
        .map(|p| camera.to_camera(p))
        .collect();
    let screen: Vec<(f64, f64)> = cam_pos
        .par_iter()
        .map(|c| {
            if c.z >= near {
                camera.project(c)
            } else {
                (f64::NAN, f64::NAN)
            }
        })
        .collect();
    Projected { cam_pos, screen }
}

/// Whether triangle `t` survives culling: its object is not culled (`cull` sign 0), or
/// the triangle faces the side of it that the camera sees.
fn kept(geometry: &Geometry, cull: &[i8], camera: &Camera, t: usize) -> bool {
    let sign = cull
        .get(geometry.tri_object[t] as usize)
        .copied()
        .unwrap_or(0);
    if sign == 0 {
        return true;
    }
    let a = geometry.positions[geometry.triangles[t][0] as usize] - camera.origin;
    let n = geometry.face_normals[t];
    let facing = f64::from(n.x) * a.x + f64::from(n.y) * a.y + f64::from(n.z) * a.z;
    facing * f64::from(sign) <= 0.0
}

/// The pieces of the triangles the near plane leaves whole, in triangle order (culled
/// and off-screen ones dropped, so the frame's set-up stays compact), chunk by chunk of
/// triangles, each chunk's pieces written once where they stay (a flat filtered collect
/// would write them all twice); then those of the few it cuts.
fn set_up_pieces(
    geometry: &Geometry,
    camera: &Camera,
    options: &RasterOptions,
    vertices: &Projected,
) -> Pieces {
    let Projected { cam_pos, screen } = vertices;
    let n = geometry.triangles.len();
    let cull = geometry.cull_signs(&camera.origin);
    let keep = |t: usize| kept(geometry, &cull, camera, t);
    let first: Vec<Vec<SetupTri>> = (0..n.div_ceil(Pieces::CHUNK))
        .into_par_iter()
        .map(|c| {
            let ts = c * Pieces::CHUNK..((c + 1) * Pieces::CHUNK).min(n);
            let mut pieces = Vec::with_capacity(ts.len());
            pieces.extend(ts.filter_map(|t| {
                if keep(t) {
                    setup_triangle(geometry, cam_pos, screen, camera, options, t)
                } else {
                    None
                }
            }));
            pieces
        })
        .collect();
    let any_behind = cam_pos.par_iter().any(|p| p.z < options.near);
    let second: Vec<(SetupTri, ClipBary)> = (0..if any_behind { n } else { 0 })
        .into_par_iter()
        .filter(|&t| {
            let z = geometry.triangles[t].map(|i| cam_pos[i as usize].z >= options.near);
            z.iter().any(|&b| b) && !z.iter().all(|&b| b) && keep(t)
        })
        .flat_map_iter(|t| {
            (0..2).filter_map(move |piece| {
                clipped_piece(geometry, cam_pos, camera, options, t, piece)
            })
        })
        .collect();
    Pieces { first, second }
}

/// What every band of a frame's tiles reads.
struct TileFrame<'a> {
    geometry: &'a Geometry,
    setup: &'a Pieces,
    bins: &'a Bins,
    offsets: &'a [(f64, f64)],
    /// The frame's width in pixels.
    width: usize,
    /// A tile's edge in pixels.
    tile: usize,
    tiles_x: usize,
}

/// Band `ty` of tiles (the frame's rows `ty · tile ..`, `band` their pixels): each tile at
/// each sample offset z-buffered, then handed to `shade_tile`.
fn raster_band<P, F>(frame: &TileFrame<'_>, ty: usize, band: &mut [P], shade_tile: &F)
where
    F: Fn(TileSpan, TilePixels<'_, P>, &[Option<Fragment>]),
{
    let TileFrame {
        geometry,
        setup,
        bins,
        offsets,
        width: w,
        tile,
        tiles_x,
    } = *frame;
    let band_h = band.len() / w;
    let mut zbuf = vec![0f64; tile * tile];
    let mut hit = vec![(u32::MAX, [0f64; 2]); tile * tile];
    let mut frags: Vec<Option<Fragment>> = vec![None; tile * tile];
    for tx in 0..tiles_x {
        let x0 = tx * tile;
        let x1 = (x0 + tile).min(w);
        let y0 = ty * tile;
        let y1 = y0 + band_h;
        let run = x1 - x0;
        let items = bins.tile(ty * tiles_x + tx);
        for (s, &(ox, oy)) in offsets.iter().enumerate() {
            let span = TileSpan {
                x0: x0 as u32,
                y0: y0 as u32,
                width: run as u32,
                height: band_h as u32,
                sample: s,
                offset: (ox, oy),
            };
            let pixels = TilePixels {
                band: &mut *band,
                stride: w,
                x0,
                width: run,
            };
            let frags = &mut frags[..run * band_h];
            if items.is_empty() {
                // Nothing covers this tile: every sample sees the background.
                frags.fill(None);
            } else {
                zbuf.fill(0.0);
                hit.fill((u32::MAX, [0.0; 2]));
                for &i in items {
                    if let Some(st) = setup.tri(i as usize) {
                        raster_one(st, i, (x0, x1, y0, y1), (ox, oy), tile, &mut zbuf, &mut hit);
                    }
                }
                resolve_fragments(geometry, setup, (&zbuf, &hit), tile, run, frags);
            }
            shade_tile(span, pixels, frags);
        }
    }
}

/// The tile's fragments from its z-buffer: `frags` row-major, `run` per row, from the
/// buffers' rows of `tile`.
fn resolve_fragments(
    geometry: &Geometry,
    setup: &Pieces,
    (zbuf, hit): (&[f64], &[(u32, [f64; 2])]),
    tile: usize,
    run: usize,
    frags: &mut [Option<Fragment>],
) {
    for (k, row) in frags.chunks_mut(run).enumerate() {
        for (i, slot) in row.iter_mut().enumerate() {
            let l = k * tile + i;
            let (si, l01) = hit[l];
            let (l0, l1) = (l01[0], l01[1]);
            let lam = [l0, l1, 1.0 - l0 - l1];
            *slot = if si == u32::MAX {
                None
            } else {
                setup
                    .get(si as usize)
                    .map(|(st, clip)| fragment(geometry, st, clip, lam, zbuf[l]))
            };
        }
    }
}

/// The set-up pieces of a frame: those of the triangles the near plane does not cut
/// (`first`, chunk by chunk of [`Pieces::CHUNK`] triangles, each chunk's culled and
/// off-screen ones dropped), then the pieces of the triangles it cuts (`second`, with
/// their barycentric maps). Piece `i` below `first.len() · CHUNK` is entry `i % CHUNK` of
/// chunk `i / CHUNK`, which is a hole past that chunk's kept pieces; piece
/// `first.len() · CHUNK + k` is `second[k]`. Indices keep triangle order.
struct Pieces {
    first: Vec<Vec<SetupTri>>,
    second: Vec<(SetupTri, ClipBary)>,
}

impl Pieces {
    const SHIFT: u32 = 10;
    const CHUNK: usize = 1 << Self::SHIFT;

    /// One past the largest piece index (holes included).
    fn index_end(&self) -> usize {
        (self.first.len() << Self::SHIFT) + self.second.len()
    }

    #[inline]
    fn tri(&self, i: usize) -> Option<&SetupTri> {
        self.get(i).map(|(p, _)| p)
    }

    #[inline]
    fn get(&self, i: usize) -> Option<(&SetupTri, Option<&ClipBary>)> {
        let firsts = self.first.len() << Self::SHIFT;
        if i < firsts {
            self.first
                .get(i >> Self::SHIFT)?
                .get(i & (Self::CHUNK - 1))
                .map(|p| (p, None))
        } else {
            self.second.get(i - firsts).map(|(p, c)| (p, Some(c)))
        }
    }
}

/// Piece indices per tile, in piece order (empty boxes belong to no tile).
struct Bins {
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Bins {
    fn tile(&self, t: usize) -> &[u32] {
        let lo = self.start[t] as usize;
        let hi = self.start[t + 1] as usize;
        &self.items[lo..hi]
    }
}

fn bin(pieces: &Pieces, tile: usize, tiles_x: usize, tiles_y: usize) -> Bins {
    // Tile ranges `(x0, x1, y0, y1)` inclusive, or `None` for an empty box.
    let range = |i: usize| {
        let b = pieces.tri(i)?.bbox;
        (b[2] > b[0] && b[3] > b[1]).then(|| {
            (
                b[0] as usize / tile,
                ((b[2] as usize - 1) / tile).min(tiles_x - 1),
                b[1] as usize / tile,
                ((b[3] as usize - 1) / tile).min(tiles_y - 1),
            )
        })
    };
    let n = tiles_x * tiles_y;
    // Consecutive runs of pieces are binned in parallel, each into its own per-tile lists;
    // concatenating the runs' lists tile by tile keeps every tile's pieces in piece order.
    const RUN: usize = 8192;
    let end = pieces.index_end();
    let runs: Vec<Vec<Vec<u32>>> = (0..end.div_ceil(RUN))
        .into_par_iter()
        .map(|r| {
            let mut lists = vec![Vec::new(); n];
            for i in r * RUN..((r + 1) * RUN).min(end) {
                if let Some((a, b, c, d)) = range(i) {
                    for ty in c..=d {
                        for tx in a..=b {
                            lists[ty * tiles_x + tx].push(i as u32);
                        }
                    }
                }
            }
            lists
        })
        .collect();
    let mut start = Vec::with_capacity(n + 1);
    let total: usize = runs.iter().flatten().map(Vec::len).sum();
    let mut items = Vec::with_capacity(total);
    start.push(0);
    for t in 0..n {
        for run in &runs {
            items.extend_from_slice(&run[t]);
        }
        start.push(items.len() as u32);
    }
    Bins { start, items }
}

fn raster_one(
    s: &SetupTri,
    index: u32,
    (x0, x1, y0, y1): (usize, usize, usize, usize),
    (ox, oy): (f64, f64),
    tile: usize,
    zbuf: &mut [f64],
    hit: &mut [(u32, [f64; 2])],
) {
    let [bx0, by0, bx1, by1] = s.bbox.map(|v| v as usize);
    let (xa, xb) = (bx0.max(x0), bx1.min(x1));
    let (ya, yb) = (by0.max(y0), by1.min(y1));
    if xa >= xb || ya >= yb {
        return;
    }
    let [e0, e1, e2] = s.edges();
    // The three edge functions are tested without early exits: the small triangles of a
    // dense mesh cover a pixel or two of their box, and data-dependent branches per edge
    // would mostly mispredict.
    let ins = |l: f64, e: &Edge| l > 0.0 || (l == 0.0 && e.owns);
    for y in ya..yb {
        let py = y as f64 + oy;
        let (r0, r1, r2) = (e0.row(py), e1.row(py), e2.row(py));
        let row = (y - y0) * tile;
        for x in xa..xb {
            let px = x as f64 + ox;
            let (l0, l1, l2) = (e0.at(r0, px), e1.at(r1, px), e2.at(r2, px));
            let inside = ins(l0, &e0) & ins(l1, &e1) & ins(l2, &e2);
            let lam = [l0 * s.inv_area, l1 * s.inv_area, l2 * s.inv_area];
            let iz = lam[0] * s.inv_z[0] + lam[1] * s.inv_z[1] + lam[2] * s.inv_z[2];
            let l = row + (x - x0);
            if let (Some(z), Some(h)) = (zbuf.get_mut(l), hit.get_mut(l))
                && inside
                && iz > *z
            {
                *z = iz;
                *h = (index, [lam[0], lam[1]]);
            }
        }
    }
}

fn fragment(
    g: &Geometry,
    s: &SetupTri,
    clip: Option<&ClipBary>,
    lam: [f64; 3],
    inv_z: f64,
) -> Fragment {
    // Perspective-correct weights over the screen vertices.
    let w = [
        lam[0] * s.inv_z[0],
        lam[1] * s.inv_z[1],
        lam[2] * s.inv_z[2],
    ];
    let sum = w[0] + w[1] + w[2];
    let mut b = [w[0] / sum, w[1] / sum, w[2] / sum];
    if let Some(c) = clip {
        let mut o = [0f64; 3];
        for (k, bk) in b.iter().enumerate() {
            for j in 0..3 {
                o[j] += bk * c[k][j];
            }
        }
        b = o;
    }
    let t = s.tri as usize;
    Fragment {
        triangle: s.tri,
        object: g.tri_object[t],
        domain: g.tri_domain[t],
        bary: b.map(|v| v as f32),
        depth: 1.0 / inv_z,
    }
}

/// Projects triangle `t` when the near plane leaves it whole (`None` when it cuts it,
/// when the triangle lies behind it, or when its object is excluded).
fn setup_triangle(
    g: &Geometry,
    cam_pos: &[Vec3],
    screen: &[(f64, f64)],
    camera: &Camera,
    options: &RasterOptions,
    t: usize,
) -> Option<SetupTri> {
    if options.exclude_object == Some(g.tri_object[t]) {
        return None;
    }
    let idx = g.triangles[t];
    let c = idx.map(|i| cam_pos[i as usize]);
    if c.iter().all(|p| p.z >= options.near) {
        setup_screen(camera, idx.map(|i| screen[i as usize]), c, t as u32)
    } else {
        None
    }
}

/// Piece `piece` (0 or 1) of triangle `t` clipped against the near plane
/// (Sutherland–Hodgman, carrying barycentrics: a triangle or a quadrilateral, fanned).
fn clipped_piece(
    g: &Geometry,
    cam_pos: &[Vec3],
    camera: &Camera,
    options: &RasterOptions,
    t: usize,
    piece: usize,
) -> Option<(SetupTri, ClipBary)> {
    if options.exclude_object == Some(g.tri_object[t]) {
        return None;
    }
    let idx = g.triangles[t];
    let c = idx.map(|i| cam_pos[i as usize]);
    let near = options.near;
    let ident = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut poly = [(Vec3::zeros(), [0.0; 3]); 4];
    let mut len = 0;
    for k in 0..3 {
        let (p, bp) = (c[k], ident[k]);
        let (q, bq) = (c[(k + 1) % 3], ident[(k + 1) % 3]);
        if p.z >= near && len < 4 {
            poly[len] = (p, bp);
            len += 1;
        }
        if (p.z >= near) != (q.z >= near) && len < 4 {
            // Interpolate from the endpoint with the smaller vertex index, so the
            // triangle on the other side of this edge gets the same point.
            let ((p0, b0), (p1, b1)) = if idx[k] <= idx[(k + 1) % 3] {
                ((p, bp), (q, bq))
            } else {
                ((q, bq), (p, bp))
            };
            let s = (near - p0.z) / (p1.z - p0.z);
            let mut x = p0 + (p1 - p0) * s;
            x.z = near;
            let bx = [
                b0[0] + (b1[0] - b0[0]) * s,
                b0[1] + (b1[1] - b0[1]) * s,
                b0[2] + (b1[2] - b0[2]) * s,
            ];
            poly[len] = (x, bx);
            len += 1;
        }
    }
    let k = piece + 1;
    if k + 1 >= len {
        return None;
    }
    let (a, b, c2) = (poly[0], poly[k], poly[k + 1]);
    project(camera, [a.0, b.0, c2.0], t as u32).map(|s| (s, [a.1, b.1, c2.1]))
}

fn project(camera: &Camera, c: [Vec3; 3], tri: u32) -> Option<SetupTri> {
    setup_screen(camera, c.map(|v| camera.project(&v)), c, tri)
}

/// Sets up a triangle from its screen positions `p` and camera-space corners `c`.
fn setup_screen(camera: &Camera, p: [(f64, f64); 3], c: [Vec3; 3], tri: u32) -> Option<SetupTri> {
    // Doubled signed area from edge 0's function at vertex 0.
    let raw = |a: (f64, f64), b: (f64, f64), q: (f64, f64)| {
        (b.0 - a.0) * (q.1 - a.1) - (b.1 - a.1) * (q.0 - a.0)
    };
    let area = raw(p[1], p[2], p[0]);
    if !(area.is_finite() && area != 0.0) {
        return None;
    }
    let orient = area.signum();
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let min_x = p.iter().map(|q| q.0).fold(f64::INFINITY, f64::min);
    let max_x = p.iter().map(|q| q.0).fold(f64::NEG_INFINITY, f64::max);
    let min_y = p.iter().map(|q| q.1).fold(f64::INFINITY, f64::min);
    let max_y = p.iter().map(|q| q.1).fold(f64::NEG_INFINITY, f64::max);
    if max_x < 0.0 || max_y < 0.0 || min_x >= w || min_y >= h {
        return None;
    }
    // Sample `x + ox`, `ox ∈ [0, 1)`, can reach `min_x` only from pixel `floor(min_x)` on.
    let x0 = min_x.floor().max(0.0) as u32;
    let y0 = min_y.floor().max(0.0) as u32;
    let x1 = (max_x.floor() + 1.0).min(w) as u32;
    let y1 = (max_y.floor() + 1.0).min(h) as u32;
    if x0 >= x1 || y0 >= y1 {
        return None;
    }
    Some(SetupTri {
        p,
        inv_area: 1.0 / area.abs(),
        orient,
        inv_z: c.map(|v| 1.0 / v.z),
        bbox: [x0, y0, x1, y1],
        tri,
    })
}

#[cfg(test)]
mod tests;
