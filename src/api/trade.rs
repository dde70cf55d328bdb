//! The JSON of `lensfit trade` and `POST /v1/trade` (`report.json`; its schema, field by
//! field, is in the README): wire types converted by hand from [`crate::trade::Report`],
//! and the Markdown table (`report.md`).

use serde::{Deserialize, Serialize};

use crate::api::auto::AutoReport;
use crate::trade::{DomainBudget, MapLevel, Report, Row};

/// The whole report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TradeReport {
    /// The scene measured.
    pub scene: SceneDto,
    /// The `ray-traced` reference every error is measured against.
    pub reference: ReferenceDto,
    /// Timed runs of each configuration.
    pub runs: u32,
    /// Whether peak memory was measured (`peak_memory_bytes` is `null` otherwise).
    pub memory_measured: bool,
    /// One entry per configuration.
    pub configurations: Vec<ConfigurationDto>,
    /// The labels of the configurations on the Pareto front of (median time, p95 error),
    /// fastest first.
    pub pareto_front: Vec<String>,
    /// What was left out or should be known.
    pub notes: Vec<String>,
    /// `tradeoff.png`, base64 (the HTTP answer only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tradeoff_png: Option<String>,
    /// `sheet.png`, base64 (the HTTP answer only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sheet_png: Option<String>,
}

/// The scene measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneDto {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Samples per pixel of every configuration (the scene's).
    pub spp: u32,
    /// Objects in the scene.
    pub objects: usize,
    /// Glass objects.
    pub glass_objects: usize,
    /// Glass meshes (the objects whose lens-domain budget is varied).
    pub glass_meshes: usize,
    /// `grid`, `cube`, `equirect` or `scene`.
    pub environment: String,
    /// The background map's texels a cube face (an equirectangular map's width).
    pub map_resolution: usize,
}

/// The reference render.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceDto {
    /// Always `ray-traced`.
    pub model: String,
    /// Its samples per pixel.
    pub spp: u32,
    /// Pixels whose centre ray meets glass: the region of the angle errors.
    pub object_pixels: usize,
    /// Those eroded by one pixel: the region of PSNR and SSIM.
    pub eroded_pixels: usize,
    /// Its wall time, seconds (rendered once, untimed as a configuration).
    pub time_s: f64,
}

/// One configuration and its figures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigurationDto {
    /// A short name, unique in the report.
    pub label: String,
    /// The refraction model.
    pub model: String,
    /// Texels a face of the cube map looked up; `null`: the scene's own map.
    pub map_texels: Option<usize>,
    /// The glass meshes' lens-domain budget.
    pub budget: BudgetDto,
    /// The lenses the frame refracts through, over the glass objects: one per fitted or
    /// ball lens, each lens of a split mesh (`paraxial-lens`), each cap sheet of a mesh
    /// under `exact-lens` (one or two a lens domain); 0 for the models without lenses.
    pub lenses: usize,
    /// Wall time of a whole job (preparation and frame).
    pub time: TimeDto,
    /// The process's peak resident memory during the runs, bytes; `null` where it
    /// cannot be measured.
    pub peak_memory_bytes: Option<u64>,
    /// Error against the reference.
    pub error: ErrorDto,
    /// Whether it is on the Pareto front.
    pub pareto: bool,
    /// Under `auto` only: what it chose per lens domain and the share of the first
    /// run's glass samples it traced exactly.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub auto: Option<AutoReport>,
}

/// A lens-domain budget.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BudgetDto {
    /// `scene` (as the scene says), `per-solid` (one lens per separate solid),
    /// `max-domains` (split up to `max_domains`, tolerance 1e-6 rad) or `default`
    /// (tolerance 0.01 rad, at most 256 domains).
    pub kind: String,
    /// The cap of `max-domains`; `null` otherwise.
    pub max_domains: Option<usize>,
}

/// Wall times, seconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeDto {
    /// Median of the runs.
    pub median_s: f64,
    /// Fastest run.
    pub min_s: f64,
    /// Slowest run.
    pub max_s: f64,
    /// Every run, in the order run.
    pub runs_s: Vec<f64>,
}

/// Error against the reference.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorDto {
    /// Pixels the angles are measured over.
    pub pixels: usize,
    /// Mean exit-direction angle, degrees.
    pub mean_deg: f64,
    /// Median angle.
    pub p50_deg: f64,
    /// 95th-percentile angle.
    pub p95_deg: f64,
    /// Largest angle.
    pub max_deg: f64,
    /// PSNR of the sRGB image on the eroded region, dB; `null` when the region is empty
    /// or the images agree exactly there.
    pub psnr_db: Option<f64>,
    /// SSIM of the sRGB image on the eroded region; `null` when the region is empty.
    pub ssim: Option<f64>,
}

impl From<&Row> for ConfigurationDto {
    fn from(r: &Row) -> Self {
        let (kind, max_domains) = match r.config.domains {
            DomainBudget::Scene => ("scene", None),
            DomainBudget::PerSolid => ("per-solid", None),
            DomainBudget::MaxDomains(k) => ("max-domains", Some(k)),
            DomainBudget::Default => ("default", None),
        };
        let a = &r.error.angle;
        ConfigurationDto {
            label: r.label.clone(),
            model: r.config.model.name().to_string(),
            map_texels: match r.config.map {
                MapLevel::Full => None,
                MapLevel::Cube(n) => Some(n),
            },
            budget: BudgetDto {
                kind: kind.to_string(),
                max_domains,
            },
            lenses: r.lenses,
            time: TimeDto {
                median_s: r.time.median_s,
                min_s: r.time.min_s,
                max_s: r.time.max_s,
                runs_s: r.time.runs_s.clone(),
            },
            peak_memory_bytes: r.peak_memory_bytes,
            error: ErrorDto {
                pixels: a.count,
                mean_deg: a.mean_deg,
                p50_deg: a.p50_deg,
                p95_deg: a.p95_deg,
                max_deg: a.max_deg,
                psnr_db: r.error.psnr_db,
                ssim: r.error.ssim,
            },
            pareto: r.pareto,
            auto: r.auto.as_ref().map(|a| AutoReport::new(&a.plan, a.samples)),
        }
    }
}

impl From<&Report> for TradeReport {
    fn from(r: &Report) -> Self {
        let mut front: Vec<&Row> = r.rows.iter().filter(|row| row.pareto).collect();
        front.sort_by(|a, b| a.time.median_s.total_cmp(&b.time.median_s));
        TradeReport {
            scene: SceneDto {
                width: r.scene.width,
                height: r.scene.height,
                spp: r.scene.spp,
                objects: r.scene.objects,
                glass_objects: r.scene.glass_objects,
                glass_meshes: r.scene.glass_meshes,
                environment: r.scene.environment.to_string(),
                map_resolution: r.scene.map_resolution,
            },
            reference: ReferenceDto {
                model: "ray-traced".to_string(),
                spp: r.reference.spp,
                object_pixels: r.reference.object_pixels,
                eroded_pixels: r.reference.eroded_pixels,
                time_s: r.reference.time_s,
            },
            runs: r.runs,
            memory_measured: r.memory_measured,
            configurations: r.rows.iter().map(ConfigurationDto::from).collect(),
            pareto_front: front.iter().map(|row| row.label.clone()).collect(),
            notes: r.notes.clone(),
            tradeoff_png: None,
            sheet_png: None,
        }
    }
}

/// `report.md`: a line on the scene and the reference, then one table row per
/// configuration (Pareto-front rows marked ★), what `auto` chose, then the notes.
pub fn markdown(r: &TradeReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{}×{} px, {} spp, {} environment ({} texels a face); reference: ray-traced at {} spp \
         ({} object pixels, {:.2} s); {} timed run{} a configuration, interleaved.\n",
        r.scene.width,
        r.scene.height,
        r.scene.spp,
        r.scene.environment,
        r.scene.map_resolution,
        r.reference.spp,
        r.reference.object_pixels,
        r.reference.time_s,
        r.runs,
        if r.runs == 1 { "" } else { "s" },
    );
    s.push_str(
        "| configuration | lenses | time median (min–max) | peak RSS | mean° | p95° | PSNR dB | SSIM | front |\n",
    );
    s.push_str("|---|--:|--:|--:|--:|--:|--:|--:|:-:|\n");
    for c in &r.configurations {
        let mem = c
            .peak_memory_bytes
            .map_or("–".to_string(), |b| format!("{:.0} MB", b as f64 / 1e6));
        let _ = writeln!(
            s,
            "| {} | {} | {} ({}–{}) | {} | {} | {} | {} | {} | {} |",
            c.label,
            c.lenses,
            seconds(c.time.median_s),
            seconds(c.time.min_s),
            seconds(c.time.max_s),
            mem,
            degrees(c.error.mean_deg),
            degrees(c.error.p95_deg),
            c.error
                .psnr_db
                .map_or("–".to_string(), |v| format!("{v:.1}")),
            c.error.ssim.map_or("–".to_string(), |v| format!("{v:.3}")),
            if c.pareto { "★" } else { "" },
        );
    }
    for c in &r.configurations {
        if let Some(auto) = &c.auto {
            let _ = writeln!(s, "\n`{}` chose:\n\n```", c.label);
            for line in auto.lines() {
                let _ = writeln!(s, "{line}");
            }
            s.push_str("```\n");
        }
    }
    for n in &r.notes {
        let _ = writeln!(s, "\n- {n}");
    }
    s
}

/// An angle in three significant digits (`0.000123`, `1.23`, `123`).
fn degrees(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let digits = (2 - v.abs().log10().floor() as i32).max(0) as usize;
    format!("{v:.digits$}")
}

fn seconds(v: f64) -> String {
    if v < 1.0 {
        format!("{:.1} ms", v * 1e3)
    } else {
        format!("{v:.2} s")
    }
}
