//! The JSON of what `"refraction": "auto"` chose ([`crate::render::auto::Plan`]) and how
//! the frame went: `lensfit render --json`'s `auto` field, the `x-lensfit-auto` header
//! of `POST /v1/render`, and the trade report's.
//!
//! ```json
//! { "budget_deg": 0.1172, "default_budget": true, "probes": 2911,
//!   "glass_samples": 108000, "traced_samples": 1210, "traced_share": 0.0112,
//!   "domains": [ { "object": 0, "domain": 0, "model": "exact-lens", "probes": 1024,
//!                  "reflected_share": 0.0,
//!                  "estimate": { "p95_deg": 0.03, "mean_deg": 0.01, "traced_share": 0.01,
//!                                "sheets": false },
//!                  "candidates": [ { "model": "none", "p95_deg": 35.1, "mean_deg": 20.3,
//!                                    "traced_share": 0.0, "sheets": false } ] } ] }
//! ```

use serde::{Deserialize, Serialize};

use crate::render::SampleCounts;
use crate::render::auto::{Estimate, Plan};

/// The domains the `x-lensfit-auto` header lists, at most ([`AutoReport::header_value`]).
pub const HEADER_DOMAINS: usize = 32;

/// `auto`'s choice and the frame's fallback share.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AutoReport {
    /// The error budget (degrees, 95th percentile of the exit-direction error).
    pub budget_deg: f64,
    /// Whether the budget is the default: the angle one pixel subtends.
    pub default_budget: bool,
    /// Probe rays traced to estimate each model's error.
    pub probes: usize,
    /// Samples of the frame that met glass (absent before a frame is rendered).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub glass_samples: Option<u64>,
    /// Of those, the samples traced exactly.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub traced_samples: Option<u64>,
    /// `traced_samples / glass_samples` (0 without glass samples).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub traced_share: Option<f64>,
    /// Per glass object and lens domain, what carries its samples.
    pub domains: Vec<DomainReport>,
}

/// One lens domain's choice.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DomainReport {
    /// The object's index in the scene.
    pub object: usize,
    /// The domain's index in the object (a mesh's separate solid).
    pub domain: usize,
    /// The model chosen, or `ray-traced` where none was within the budget.
    pub model: String,
    /// Probe rays that entered the domain.
    pub probes: usize,
    /// Under Fresnel, the share of those whose exact path reflects more than 1/255 of
    /// its light back inside, which no candidate follows (0 without Fresnel).
    pub reflected_share: f64,
    /// The chosen model's estimate (absent when traced exactly).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate: Option<EstimateReport>,
    /// Every candidate's estimate, cheapest first.
    pub candidates: Vec<CandidateReport>,
}

/// An estimate, without its model's name.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EstimateReport {
    /// 95th percentile of the exit-direction error over the probes (degrees).
    pub p95_deg: f64,
    /// Mean of it (degrees).
    pub mean_deg: f64,
    /// The share of the probes the model cannot carry, traced exactly.
    pub traced_share: f64,
    /// `exact-lens` through the mesh's cap sheets rather than its one fitted lens.
    pub sheets: bool,
}

/// A candidate model's estimate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CandidateReport {
    /// The model.
    pub model: String,
    /// See [`EstimateReport`].
    #[serde(flatten)]
    pub estimate: EstimateReport,
}

impl From<&Estimate> for EstimateReport {
    fn from(e: &Estimate) -> EstimateReport {
        EstimateReport {
            p95_deg: e.p95_deg,
            mean_deg: e.mean_deg,
            traced_share: e.traced_share,
            sheets: e.sheets,
        }
    }
}

impl AutoReport {
    /// The report of `plan`, with the frame's counts when it has been rendered.
    pub fn new(plan: &Plan, samples: Option<SampleCounts>) -> AutoReport {
        AutoReport {
            budget_deg: plan.budget_deg,
            default_budget: plan.default_budget,
            probes: plan.probes,
            glass_samples: samples.map(|s| s.glass),
            traced_samples: samples.map(|s| s.traced),
            traced_share: samples.map(|s| s.traced_share()),
            domains: plan
                .choices
                .iter()
                .map(|c| DomainReport {
                    object: c.object,
                    domain: c.domain,
                    model: c.carrier.name().to_string(),
                    probes: c.probes,
                    reflected_share: c.reflected_share,
                    estimate: c.chosen().map(EstimateReport::from),
                    candidates: c
                        .estimates
                        .iter()
                        .map(|e| CandidateReport {
                            model: e.model.name().to_string(),
                            estimate: e.into(),
                        })
                        .collect(),
                })
                .collect(),
        }
    }

    /// The `x-lensfit-auto` header of `POST /v1/render`: compact JSON of the budget, the
    /// frame's share of samples traced exactly and, for the first
    /// [`HEADER_DOMAINS`] domains, the model and its estimated p95 (`null` where traced),
    /// with `domains_omitted` counting the rest. ASCII only, as a header must be.
    pub fn header_value(&self) -> String {
        let domains: Vec<serde_json::Value> = self
            .domains
            .iter()
            .take(HEADER_DOMAINS)
            .map(|d| {
                serde_json::json!({
                    "object": d.object, "domain": d.domain, "model": d.model,
                    "sheets": d.estimate.is_some_and(|e| e.sheets),
                    "p95_deg": d.estimate.map(|e| e.p95_deg),
                })
            })
            .collect();
        serde_json::json!({
            "budget_deg": self.budget_deg,
            "default_budget": self.default_budget,
            "traced_share": self.traced_share,
            "domains": domains,
            "domains_omitted": self.domains.len().saturating_sub(HEADER_DOMAINS),
        })
        .to_string()
    }

    /// One line per domain for a person: `object 0 domain 0: exact-lens (p95 0.031° on
    /// 1024 probes, 1.1% traced)`, after a line with the budget and the frame's share.
    pub fn lines(&self) -> Vec<String> {
        let budget = if self.default_budget {
            format!("{:.4}° (one pixel)", self.budget_deg)
        } else {
            format!("{:.4}°", self.budget_deg)
        };
        let share = self.traced_share.map_or(String::new(), |s| {
            format!("; {:.2}% of the glass samples traced exactly", 100.0 * s)
        });
        let mut out = vec![format!(
            "auto: budget p95 ≤ {budget}, {} probes{share}",
            self.probes
        )];
        for d in &self.domains {
            let why = match &d.estimate {
                Some(e) => format!(
                    "{}estimated p95 {:.4}° on {} probes, {:.1}% of them traced",
                    if e.sheets {
                        "through its cap sheets, "
                    } else {
                        ""
                    },
                    e.p95_deg,
                    d.probes,
                    100.0 * e.traced_share
                ),
                None if d.probes == 0 && d.reflected_share > 0.0 => {
                    "with Fresnel, at this index every exit reflects more than 1/255 of its \
                     light inside, which only a trace follows: the frame is ray-traced's, not \
                     probed"
                        .to_string()
                }
                None if d.probes == 0 => "no probe entered it".to_string(),
                None => {
                    let best = d
                        .candidates
                        .iter()
                        .min_by(|a, b| a.estimate.p95_deg.total_cmp(&b.estimate.p95_deg));
                    let best = best.map_or(String::new(), |c| {
                        format!(
                            "; closest: {}{} at p95 {:.3}° with {:.1}% of its rays traced",
                            c.model,
                            if c.estimate.sheets {
                                " through its cap sheets"
                            } else {
                                ""
                            },
                            c.estimate.p95_deg,
                            100.0 * c.estimate.traced_share
                        )
                    });
                    let reflected = if d.reflected_share > 0.0 {
                        format!(
                            "; {:.1}% of its probes reflect more than 1/255 of their light \
                             inside, which only a trace follows",
                            100.0 * d.reflected_share
                        )
                    } else {
                        String::new()
                    };
                    format!(
                        "no model carries it within the budget for less than a trace, on {} \
                         probes{best}{reflected}",
                        d.probes
                    )
                }
            };
            out.push(format!(
                "  object {} domain {}: {} ({why})",
                d.object, d.domain, d.model
            ));
        }
        out
    }
}
