//! The trade's two charts as PNG bytes: [`tradeoff_png`] (p95 exit-direction error
//! against median time, log axes, the Pareto front drawn as a line) and [`sheet_png`]
//! (a contact sheet: each configuration's image over its per-pixel error heat map, on one
//! colour scale with a colour bar).
//!
//! Drawn with `plotters` into a buffer (its bitmap backend, no file), encoded by `image`.
//! Text is DejaVu Sans, a subset of it checked in at `assets/fonts/` with its licence,
//! through `ab_glyph`: no system font is looked up.

use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use super::{Images, Report};
use crate::error::{Error, Result};
use crate::render::scene::RefractionModel;

/// The font's family name in `plotters`' table.
const FAMILY: &str = "sans-serif";

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans-subset.ttf");

/// Registers the font once; an error when it does not parse.
fn font_ready() -> Result<()> {
    static READY: OnceLock<bool> = OnceLock::new();
    let ok = *READY.get_or_init(|| register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(Error::Chart("the built-in font does not parse".to_string()))
    }
}

fn chart_err(e: impl std::fmt::Display) -> Error {
    Error::Chart(e.to_string())
}

fn text(size: u32) -> TextStyle<'static> {
    TextStyle::from((FAMILY, size).into_font()).color(&BLACK)
}

/// The colour of a model's points and tiles.
fn model_color(model: RefractionModel) -> RGBColor {
    let i = super::models().position(|m| m == model).unwrap_or(0);
    const PALETTE: [RGBColor; 8] = [
        RGBColor(120, 120, 120),
        RGBColor(148, 103, 189),
        RGBColor(44, 160, 44),
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(214, 39, 40),
        RGBColor(23, 190, 207),
        RGBColor(140, 86, 75),
    ];
    PALETTE[i % PALETTE.len()]
}

fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(chart_err)?;
    Ok(out)
}

/// The floor that a p95 error of zero is drawn at: a third of the smallest positive
/// one, or 1e-3° when none is positive.
pub fn zero_floor(report: &Report) -> f64 {
    report
        .rows
        .iter()
        .map(|r| r.error.angle.p95_deg)
        .filter(|e| *e > 0.0 && e.is_finite())
        .fold(None, |m: Option<f64>, e| Some(m.map_or(e, |m| m.min(e))))
        .map_or(1e-3, |m| m / 3.0)
}

/// Error against time: one labelled point per configuration at (median time, p95
/// angle), both axes logarithmic, the Pareto front as a line; p95 errors of zero are
/// drawn at [`zero_floor`], as the caption says.
pub fn tradeoff_png(report: &Report) -> Result<Vec<u8>> {
    font_ready()?;
    let (w, h) = (1100u32, 760u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let floor = zero_floor(report);
    let points: Vec<(f64, f64, &super::Row)> = report
        .rows
        .iter()
        .filter(|r| r.time.median_s.is_finite() && r.time.median_s > 0.0)
        .map(|r| (r.time.median_s, r.error.angle.p95_deg.max(floor), r))
        .collect();
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(chart_err)?;
        let (t_lo, t_hi) = span(points.iter().map(|p| p.0));
        let (e_lo, e_hi) = span(points.iter().map(|p| p.1));
        let zero = if report.rows.iter().any(|r| r.error.angle.p95_deg <= 0.0) {
            format!("; p95 = 0 drawn at {}°", short(floor))
        } else {
            String::new()
        };
        let caption = format!(
            "{}×{} px, {} spp, {} run{} each; reference ray-traced at {} spp{zero}",
            report.scene.width,
            report.scene.height,
            report.scene.spp,
            report.runs,
            if report.runs == 1 { "" } else { "s" },
            report.reference.spp,
        );
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, text(16))
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(64)
            .build_cartesian_2d(
                (t_lo / 1.6..t_hi * 1.6).log_scale(),
                (e_lo / 2.0..e_hi * 2.0).log_scale(),
            )
            .map_err(chart_err)?;
        chart
            .configure_mesh()
            .x_desc("median wall time per job (s), log")
            .y_desc("p95 exit-direction error (°), log")
            .label_style(text(13))
            .axis_desc_style(text(15))
            .x_label_formatter(&|v| short(*v))
            .y_label_formatter(&|v| short(*v))
            .draw()
            .map_err(chart_err)?;
        let mut front: Vec<(f64, f64)> = points
            .iter()
            .filter(|p| p.2.pareto)
            .map(|p| (p.0, p.1))
            .collect();
        front.sort_by(|a, b| a.0.total_cmp(&b.0).then(b.1.total_cmp(&a.1)));
        chart
            .draw_series(LineSeries::new(front, RED.stroke_width(2)))
            .map_err(chart_err)?
            .label("Pareto front")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
        for model in super::models() {
            let color = model_color(model);
            let of_model: Vec<_> = points
                .iter()
                .filter(|p| p.2.config.model == model)
                .collect();
            if of_model.is_empty() {
                continue;
            }
            chart
                .draw_series(of_model.iter().map(|p| {
                    EmptyElement::at((p.0, p.1))
                        + Circle::new((0, 0), 5, color.filled())
                        + Text::new(point_label(p.2), (7, -6), text(11))
                }))
                .map_err(chart_err)?
                .label(model.name())
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, color.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(text(13))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()
            .map_err(chart_err)?;
        root.present().map_err(chart_err)?;
    }
    encode_png(&buf, w, h)
}

/// A point's label on the chart: the model where it is the model's own row, else what
/// differs (the map, the budget); the colour tells the model.
fn point_label(r: &super::Row) -> String {
    use super::{DomainBudget, MapLevel};
    match (r.config.map, r.config.domains) {
        (MapLevel::Cube(n), _) => format!("{n}²"),
        (MapLevel::Full, DomainBudget::Scene) => r.config.model.name().to_string(),
        (MapLevel::Full, DomainBudget::PerSolid) => "1/solid".to_string(),
        (MapLevel::Full, DomainBudget::MaxDomains(k)) => format!("≤{k} dom."),
        (MapLevel::Full, DomainBudget::Default) => "default budget".to_string(),
    }
}

/// The smallest and largest of positive values (1 and 10 when there are none).
fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo.is_finite() {
        (lo, hi)
    } else {
        (1.0, 10.0)
    }
}

/// A number in a few significant digits.
fn short(v: f64) -> String {
    if v == 0.0 {
        return "0".to_string();
    }
    let a = v.abs();
    if !(1e-3..1e4).contains(&a) {
        return format!("{v:.0e}");
    }
    let digits = (2 - a.log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// A colour on the heat map's scale, `t` in [0, 1] (viridis, by its seven stops).
fn heat(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 7] = [
        [68.0, 1.0, 84.0],
        [68.0, 57.0, 131.0],
        [49.0, 104.0, 142.0],
        [33.0, 145.0, 140.0],
        [53.0, 183.0, 121.0],
        [144.0, 215.0, 67.0],
        [253.0, 231.0, 37.0],
    ];
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (STOPS.len() - 1) as f32;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f32;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    [0, 1, 2].map(|c| (a[c] + (b[c] - a[c]) * f).round() as u8)
}

/// The lower end of the heat maps' logarithmic scale, degrees (errors below it share its
/// colour): a hundredth of a degree, below a texel of any map lensfit builds.
pub const HEAT_FLOOR_DEG: f64 = 0.01;

/// The upper end of the heat maps' logarithmic scale: the largest p95 error over the
/// rows rounded up to a power of ten, at least ten times [`HEAT_FLOOR_DEG`].
pub fn heat_scale(report: &Report) -> f64 {
    let top = report
        .rows
        .iter()
        .map(|r| r.error.angle.p95_deg)
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let top = top.max(10.0 * HEAT_FLOOR_DEG);
    10f64.powf(top.log10().ceil())
}

/// Where `deg` falls on the scale from [`HEAT_FLOOR_DEG`] to `top`, in [0, 1].
fn heat_position(deg: f32, top: f64) -> f32 {
    let v = f64::from(deg).max(HEAT_FLOOR_DEG);
    ((v / HEAT_FLOOR_DEG).log10() / (top / HEAT_FLOOR_DEG).log10()) as f32
}

/// Where one image is drawn on the sheet.
struct Canvas<'a> {
    buf: &'a mut [u8],
    width: usize,
}

impl Canvas<'_> {
    fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        let i = (y * self.width + x) * 3;
        if let Some(px) = self.buf.get_mut(i..i + 3) {
            px.copy_from_slice(&c);
        }
    }
}

/// The contact sheet: the reference, then per configuration its image over its error
/// heat map (grey outside the object), each tile labelled, and a colour bar with ticks.
pub fn sheet_png(report: &Report, images: &Images) -> Result<Vec<u8>> {
    font_ready()?;
    let (iw, ih) = (images.width as usize, images.height as usize);
    if iw == 0
        || ih == 0
        || images.reference.len() != iw * ih * 3
        || images.rows.len() != report.rows.len()
        || images.errors.len() != report.rows.len()
    {
        return Err(Error::invalid(
            "images",
            "the images do not match the report's rows and size",
        ));
    }
    // Tiles at most 220 px on a side (small images enlarged, large ones shrunk), in
    // cells at least 170 px wide for their labels.
    let fit = 220.0 / iw.max(ih) as f64;
    let tile_w = ((iw as f64 * fit).round() as usize).max(1);
    let tile_h = ((ih as f64 * fit).round() as usize).max(1);
    let n = images.rows.len() + 1;
    let cols = n.min(6);
    let grid_rows = n.div_ceil(cols);
    let (pad, label_h, stats_h) = (10usize, 34usize, 18usize);
    let cell_w = tile_w.max(170) + pad;
    let cell_h = label_h + 2 * tile_h + 4 + stats_h + pad;
    let bar_h = 90usize;
    let width = (cols * cell_w + pad).max(520);
    let height = grid_rows * cell_h + pad + bar_h;
    let mut buf = vec![255u8; width * height * 3];
    let scale = heat_scale(report);
    // Each tile: nearest-neighbour samples of the image.
    let sample = |x: usize, y: usize| ((x * iw) / tile_w, (y * ih) / tile_h);
    let mut labels: Vec<(String, (i32, i32), u32)> = Vec::new();
    {
        let mut canvas = Canvas {
            buf: &mut buf,
            width,
        };
        for cell in 0..n {
            let (cx, cy) = (pad + (cell % cols) * cell_w, pad + (cell / cols) * cell_h);
            let (rgb, errors) = if cell == 0 {
                (&images.reference, None)
            } else {
                match images.rows.get(cell - 1) {
                    Some(rgb) => (rgb, images.errors.get(cell - 1)),
                    None => continue,
                }
            };
            for y in 0..tile_h {
                for x in 0..tile_w {
                    let (sx, sy) = sample(x, y);
                    let i = sy * iw + sx;
                    if let Some(p) = rgb.get(3 * i..3 * i + 3) {
                        canvas.put(cx + x, cy + label_h + y, [p[0], p[1], p[2]]);
                    }
                    let e = errors.and_then(|e| e.get(i)).copied();
                    let c = match (cell, e) {
                        (0, _) => {
                            // The reference's second tile: the object mask.
                            let inside = images
                                .errors
                                .first()
                                .and_then(|e| e.get(i))
                                .is_some_and(|v| !v.is_nan());
                            if inside {
                                [230, 230, 230]
                            } else {
                                [60, 60, 60]
                            }
                        }
                        (_, Some(v)) if !v.is_nan() => heat(heat_position(v, scale)),
                        _ => [60, 60, 60],
                    };
                    canvas.put(cx + x, cy + label_h + tile_h + 4 + y, c);
                }
            }
            let (title, subtitle, stats) = if cell == 0 {
                (
                    "reference".to_string(),
                    format!("ray-traced, {} spp", report.reference.spp),
                    format!("{} object pixels", report.reference.object_pixels),
                )
            } else {
                let Some(r) = report.rows.get(cell - 1) else {
                    continue;
                };
                let label = r.label.clone();
                let (title, rest) = match label.split_once(", ") {
                    Some((a, b)) => (a.to_string(), b.to_string()),
                    None => (label, "full map".to_string()),
                };
                (
                    title,
                    rest,
                    format!(
                        "p95 {}°  {} s{}",
                        short(r.error.angle.p95_deg),
                        short(r.time.median_s),
                        if r.pareto { "  front" } else { "" }
                    ),
                )
            };
            let (x, y) = (cx as i32, cy as i32);
            labels.push((title, (x, y), 13));
            labels.push((subtitle, (x, y + 16), 11));
            labels.push((stats, (x, y + (label_h + 2 * tile_h + 6) as i32), 11));
        }
        // The colour bar.
        let (bx, by, bw, bh) = (pad + 40, grid_rows * cell_h + pad + 30, 400usize, 16usize);
        for x in 0..bw {
            let c = heat(x as f32 / (bw - 1) as f32);
            for y in 0..bh {
                canvas.put(bx + x, by + y, c);
            }
        }
    }
    {
        let root =
            BitMapBackend::with_buffer(&mut buf, (width as u32, height as u32)).into_drawing_area();
        for (s, at, size) in &labels {
            root.draw(&Text::new(s.clone(), *at, text(*size)))
                .map_err(chart_err)?;
        }
        let (bx, by, bw, bh) = (
            (pad + 40) as i32,
            (grid_rows * cell_h + pad + 30) as i32,
            400i32,
            16i32,
        );
        root.draw(&Rectangle::new([(bx, by), (bx + bw, by + bh)], BLACK))
            .map_err(chart_err)?;
        root.draw(&Text::new(
            "exit-direction error against the reference (°), log scale; grey: not the object",
            (bx, by - 20),
            text(13),
        ))
        .map_err(chart_err)?;
        let decades = (scale / HEAT_FLOOR_DEG).log10().round().max(1.0) as i32;
        for k in 0..=decades {
            let x = bx + bw * k / decades;
            root.draw(&PathElement::new(
                vec![(x, by + bh), (x, by + bh + 5)],
                BLACK,
            ))
            .map_err(chart_err)?;
            let v = HEAT_FLOOR_DEG * 10f64.powi(k);
            let mut label = short(v);
            if k == 0 {
                label = format!("≤{label}");
            }
            root.draw(&Text::new(label, (x - 8, by + bh + 8), text(12)))
                .map_err(chart_err)?;
        }
        root.present().map_err(chart_err)?;
    }
    encode_png(&buf, width as u32, height as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_short() {
        assert_eq!(short(0.0), "0");
        assert_eq!(short(0.5234), "0.523");
        assert_eq!(short(12.0), "12");
        assert_eq!(short(1e-5), "1e-5");
    }

    #[test]
    fn heat_runs_from_dark_to_yellow() {
        assert_eq!(heat(0.0), [68, 1, 84]);
        assert_eq!(heat(1.0), [253, 231, 37]);
        assert_eq!(heat(f32::NAN), heat(0.0));
        assert_eq!(heat(7.0), heat(1.0));
    }
}
