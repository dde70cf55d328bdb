//! The fit request as the `lensfit fit` flags and the `POST /v1/lenses` query spell
//! it, and its one lift into a validated [`FitConfig`] and decomposition [`Budget`]:
//! the CLI and the HTTP service share these rules rather than keeping two copies.
//!
//! Without `tolerance`, `geometric_tolerance`, `max_domains` and `assignments` the mesh
//! is fitted with one lens (the paper's base case, and the `fit` JSON of the contract
//! unchanged); with any of them, it is split into lens domains under that budget (the
//! others taking their [`Budget`] defaults).

use crate::api::fit::FitResponse;
use crate::decompose::{self, Budget, Decomposition};
use crate::error::{Error, Result};
use crate::fit::FitConfig;
use crate::interrupt::Interrupt;
use crate::math::Vec3;
use crate::mesh::Mesh;

/// Index of refraction used when neither the request nor the mesh file names one.
pub const DEFAULT_IOR: f64 = 1.5;

/// The most lens domains a request may ask for (a bound on the work one request can
/// cause, beyond the budget's own rules).
pub const MAX_DOMAINS: usize = 1024;

/// A fit request as given: every field optional, nothing validated yet.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FitRequest {
    /// Index of refraction; the mesh file's own, else [`DEFAULT_IOR`], when absent.
    pub ior: Option<f64>,
    /// Direction the light travels (any non-zero length).
    pub incident: Option<Vec3>,
    /// Error budget of the lens-domain decomposition, in radians of exit direction
    /// ([`Budget::tolerance`]).
    pub tolerance: Option<f64>,
    /// Geometric error budget of the decomposition, a fraction of the object's size
    /// ([`Budget::geometric`]).
    pub geometric_tolerance: Option<f64>,
    /// Most lens domains to split the mesh into ([`Budget::max_domains`]).
    pub max_domains: Option<usize>,
    /// Split into lens domains and answer the face → domain map as well.
    pub assignments: bool,
}

impl FitRequest {
    /// Checks every parameter that does not depend on the mesh, so a bad request is
    /// refused before its mesh is parsed. Errors name the parameter.
    ///
    /// ```
    /// use lensfit::api::request::FitRequest;
    /// assert!(FitRequest::default().validate().is_ok());
    /// let bad = FitRequest { ior: Some(-1.0), ..FitRequest::default() };
    /// assert!(bad.validate().unwrap_err().to_string().contains("ior"));
    /// ```
    pub fn validate(&self) -> Result<()> {
        FitConfig::new(self.ior.unwrap_or(DEFAULT_IOR), self.incident)?;
        if let Some(budget) = self.budget() {
            budget.validate()?;
        }
        if let Some(k) = self.max_domains
            && k > MAX_DOMAINS
        {
            return Err(Error::invalid(
                "max_domains",
                format!("must be at most {MAX_DOMAINS}, got {k}"),
            ));
        }
        Ok(())
    }

    /// The decomposition budget, if the request asks for lens domains.
    pub fn budget(&self) -> Option<Budget> {
        let asked = self.tolerance.is_some()
            || self.geometric_tolerance.is_some()
            || self.max_domains.is_some()
            || self.assignments;
        asked.then(|| {
            let d = Budget::default();
            Budget {
                tolerance: self.tolerance.unwrap_or(d.tolerance),
                geometric: self.geometric_tolerance.or(d.geometric),
                max_domains: self.max_domains.unwrap_or(d.max_domains),
            }
        })
    }

    /// The request as a domain preview needs it: split into lens domains, under the
    /// default budget when it names none.
    pub fn with_domains(self) -> FitRequest {
        if self.budget().is_some() {
            return self;
        }
        FitRequest {
            max_domains: Some(Budget::DEFAULT_MAX_DOMAINS),
            ..self
        }
    }

    /// The validated fit settings for `mesh` (whose file may name the index).
    pub fn config(&self, mesh: &Mesh) -> Result<FitConfig> {
        self.validate()?;
        FitConfig::new(
            self.ior.or(mesh.ior()).unwrap_or(DEFAULT_IOR),
            self.incident,
        )
    }

    /// Fits `mesh` (one lens, or lens domains under the request's budget) and builds
    /// the `fit` JSON answer.
    pub fn fit(&self, mesh: &Mesh) -> Result<FitResponse> {
        self.fit_domains(mesh).map(|(response, _)| response)
    }

    /// [`FitRequest::fit`], also handing back the decomposition when the request asked
    /// for lens domains (for a preview of them).
    pub fn fit_domains(&self, mesh: &Mesh) -> Result<(FitResponse, Option<Decomposition>)> {
        self.fit_domains_until(mesh, &Interrupt::default())
    }

    /// [`FitRequest::fit_domains`], ending in [`Error::Interrupted`] soon after `stop`
    /// fires (checked between the stages, and inside the lens-domain search).
    pub fn fit_domains_until(
        &self,
        mesh: &Mesh,
        stop: &Interrupt,
    ) -> Result<(FitResponse, Option<Decomposition>)> {
        stop.check()?;
        let cfg = self.config(mesh)?;
        let ior = cfg.ior();
        // Statistics and fit read the mesh independently: run them side by side.
        match self.budget() {
            // One lens per separate solid.
            None => {
                let (stats, d) = rayon::join(
                    || mesh.stats(),
                    || decompose::decompose_until(mesh, &Budget::per_solid(), &cfg, stop),
                );
                let d = d?;
                let response =
                    FitResponse::from_decomposition(&stats, ior, &d, None, self.assignments);
                Ok((finite(response)?, Some(d)))
            }
            Some(budget) => {
                let (stats, d) = rayon::join(
                    || mesh.stats(),
                    || decompose::decompose_until(mesh, &budget, &cfg, stop),
                );
                let d = d?;
                let response = FitResponse::from_decomposition(
                    &stats,
                    ior,
                    &d,
                    Some(&budget),
                    self.assignments,
                );
                Ok((finite(response)?, Some(d)))
            }
        }
    }
}

/// `response` when every number in it is finite; otherwise the fit's numbers overflow
/// `f64` (a mesh or an index so extreme that a power or an area has no `f64` value).
fn finite(response: FitResponse) -> Result<FitResponse> {
    match response.first_non_finite() {
        None => Ok(response),
        Some(field) => Err(Error::Unfittable(format!(
            "the fit's {field} overflows f64 (the mesh's size or the index of refraction \
             is too extreme for its numbers to be represented); scale the mesh toward \
             unit size"
        ))),
    }
}

/// Parses `x,y,z` (three finite or non-finite decimal numbers, spaces allowed around
/// each) into a vector; whether the vector is usable is [`FitConfig`]'s to judge.
///
/// ```
/// use lensfit::api::request::parse_vec3;
/// assert_eq!(parse_vec3("0, 0,-1").unwrap(), lensfit::math::Vec3::new(0.0, 0.0, -1.0));
/// assert!(parse_vec3("1,2").is_err());
/// ```
pub fn parse_vec3(s: &str) -> Result<Vec3> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [x, y, z] = parts.as_slice() else {
        return Err(Error::invalid(
            "incident",
            format!("expected three comma-separated numbers x,y,z, got {s:?}"),
        ));
    };
    let num = |t: &str| {
        t.parse::<f64>()
            .map_err(|e| Error::invalid("incident", format!("{t:?}: {e}")))
    };
    Ok(Vec3::new(num(x)?, num(y)?, num(z)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_bad_parameter_is_named() {
        let cases = [
            (
                FitRequest {
                    ior: Some(f64::NAN),
                    ..FitRequest::default()
                },
                "ior",
            ),
            (
                FitRequest {
                    ior: Some(0.0),
                    ..FitRequest::default()
                },
                "ior",
            ),
            (
                FitRequest {
                    incident: Some(Vec3::zeros()),
                    ..FitRequest::default()
                },
                "incident",
            ),
            (
                FitRequest {
                    incident: Some(Vec3::new(f64::INFINITY, 0.0, 0.0)),
                    ..FitRequest::default()
                },
                "incident",
            ),
            (
                FitRequest {
                    tolerance: Some(0.0),
                    ..FitRequest::default()
                },
                "tolerance",
            ),
            (
                FitRequest {
                    tolerance: Some(f64::NAN),
                    ..FitRequest::default()
                },
                "tolerance",
            ),
            (
                FitRequest {
                    tolerance: Some(-1e-3),
                    ..FitRequest::default()
                },
                "tolerance",
            ),
            (
                FitRequest {
                    max_domains: Some(0),
                    ..FitRequest::default()
                },
                "max_domains",
            ),
            (
                FitRequest {
                    max_domains: Some(MAX_DOMAINS + 1),
                    ..FitRequest::default()
                },
                "max_domains",
            ),
        ];
        for (req, name) in cases {
            let err = req.validate().unwrap_err();
            assert!(
                matches!(err, Error::InvalidParameter { name: n, .. } if n == name),
                "{req:?}: {err}"
            );
        }
        let good = FitRequest {
            ior: Some(1.33),
            incident: Some(Vec3::new(0.0, 0.0, -3.0)),
            tolerance: Some(1e-3),
            geometric_tolerance: Some(1e-2),
            max_domains: Some(MAX_DOMAINS),
            assignments: true,
        };
        assert!(good.validate().is_ok());
    }

    #[test]
    fn a_budget_only_when_asked_for() {
        assert_eq!(FitRequest::default().budget(), None);
        let d = Budget::default();
        let by_count = FitRequest {
            max_domains: Some(3),
            ..FitRequest::default()
        };
        assert_eq!(
            by_count.budget(),
            Some(Budget {
                max_domains: 3,
                ..d
            })
        );
        let by_tolerance = FitRequest {
            tolerance: Some(0.2),
            ..FitRequest::default()
        };
        assert_eq!(
            by_tolerance.budget(),
            Some(Budget {
                tolerance: 0.2,
                ..d
            })
        );
    }

    #[test]
    fn vec3_parsing() {
        assert_eq!(
            parse_vec3(" 1e-3 ,2,  -0 ").unwrap(),
            Vec3::new(1e-3, 2.0, 0.0)
        );
        for bad in ["", "1,2", "1,2,3,4", "a,b,c", "1,,3"] {
            assert!(parse_vec3(bad).is_err(), "{bad:?}");
        }
    }
}
