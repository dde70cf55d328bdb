//! The route handlers: parse, admit, run the library on the blocking pool, serialise.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use axum::body::{Body, Bytes};
use axum::extract::{FromRequestParts, Query, State};
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;

use super::AppState;
use super::cache::Lookup;
use super::error::ApiError;
use super::extract::{read_body, require_json};
use super::limits::{Limits, Ticket};
use crate::api::request::{FitRequest, parse_vec3};
use crate::error::Error;
use crate::interrupt::Interrupt;
use crate::mesh::{self, Format, LoadLimits};
use crate::render::scene::{RefuseFiles, Scene, SceneLimits};
use crate::render::{self, RenderOptions};

/// The response header saying whether a fit came from the cache (`hit`) or was
/// computed for this request (`miss`).
pub const CACHE_HEADER: &str = "x-lensfit-cache";

/// `POST /v1/lenses` query parameters, as sent. Unknown parameters are refused, so a
/// misspelt one is not silently ignored.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FitQuery {
    ior: Option<f64>,
    tolerance: Option<f64>,
    max_domains: Option<usize>,
    incident: Option<String>,
    output: Option<String>,
    width: Option<u32>,
    height: Option<u32>,
}

/// What `POST /v1/lenses` answers (`?output=`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FitOutput {
    /// The `fit` JSON (the default).
    Json,
    /// The mesh as a GLB with its lenses written in (`lensfit fit --write-gltf`).
    Gltf,
    /// The domain preview of `lensfit fit --preview`, a PNG of this size.
    Preview {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
}

impl FitOutput {
    fn content_type(self) -> &'static str {
        match self {
            FitOutput::Json => "application/json",
            FitOutput::Gltf => "model/gltf-binary",
            FitOutput::Preview { .. } => "image/png",
        }
    }

    /// The bytes that tell outputs apart in the cache key.
    fn key(self) -> Vec<u8> {
        match self {
            FitOutput::Json => vec![b'j'],
            FitOutput::Gltf => vec![b'g'],
            FitOutput::Preview { width, height } => {
                let mut k = vec![b'p'];
                k.extend_from_slice(&width.to_le_bytes());
                k.extend_from_slice(&height.to_le_bytes());
                k
            }
        }
    }
}

/// The validated fit parameters of a request, and what to answer.
#[derive(Debug)]
pub struct FitParams(pub FitRequest, pub FitOutput);

impl<S: Send + Sync> FromRequestParts<S> for FitParams {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<FitParams, ApiError> {
        let Query(q) = Query::<FitQuery>::try_from_uri(&parts.uri)
            .map_err(|e| ApiError::bad_request(format!("invalid query: {}", e.body_text())))?;
        let request = FitRequest {
            ior: q.ior,
            incident: q.incident.as_deref().map(parse_vec3).transpose()?,
            tolerance: q.tolerance,
            max_domains: q.max_domains,
            ..FitRequest::default()
        };
        request.validate()?;
        let output = match (q.output.as_deref(), q.width, q.height) {
            (None | Some("json"), None, None) => FitOutput::Json,
            (Some("gltf"), None, None) => FitOutput::Gltf,
            (Some("preview"), w, h) => {
                let (dw, dh) = render::preview::DEFAULT_PREVIEW_SIZE;
                let (width, height) = (w.unwrap_or(dw), h.unwrap_or(dh));
                for (name, v) in [("width", width), ("height", height)] {
                    if v == 0 || v > render::preview::MAX_PREVIEW_SIZE {
                        return Err(ApiError::bad_request(format!(
                            "invalid {name}: must be 1..={} pixels, got {v}",
                            render::preview::MAX_PREVIEW_SIZE
                        )));
                    }
                }
                FitOutput::Preview { width, height }
            }
            (None | Some("json" | "gltf"), _, _) => {
                return Err(ApiError::bad_request(
                    "invalid query: width and height are the preview's size; they need \
                     output=preview",
                ));
            }
            (Some(other), _, _) => {
                return Err(ApiError::bad_request(format!(
                    "invalid output: {other:?}; expected json, gltf or preview"
                )));
            }
        };
        Ok(FitParams(request, output))
    }
}

/// Admission of a fit (503 when the fit queue is full).
#[derive(Debug)]
pub struct FitTicket(Ticket);

impl FromRequestParts<Arc<AppState>> for FitTicket {
    type Rejection = ApiError;

    async fn from_request_parts(_: &mut Parts, app: &Arc<AppState>) -> Result<FitTicket, ApiError> {
        app.fits.admit().map(FitTicket)
    }
}

/// Admission of a render (503 when the render queue is full).
#[derive(Debug)]
pub struct RenderTicket(Ticket);

impl FromRequestParts<Arc<AppState>> for RenderTicket {
    type Rejection = ApiError;

    async fn from_request_parts(
        _: &mut Parts,
        app: &Arc<AppState>,
    ) -> Result<RenderTicket, ApiError> {
        app.renders.admit().map(RenderTicket)
    }
}

/// The bytes that identify a request's answer besides its body: the format and
/// every parameter that changes the fit, exactly as given (defaults not filled in).
fn fit_key_parts(format: Format, r: &FitRequest) -> Vec<u8> {
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(format.name().as_bytes());
    let mut opt = |tag: u8, bits: Option<u64>| {
        out.push(tag);
        match bits {
            None => out.push(0),
            Some(b) => {
                out.push(1);
                out.extend_from_slice(&b.to_le_bytes());
            }
        }
    };
    opt(b'i', r.ior.map(f64::to_bits));
    opt(b't', r.tolerance.map(f64::to_bits));
    opt(b'g', r.geometric_tolerance.map(f64::to_bits));
    opt(b'k', r.max_domains.map(|k| k as u64));
    opt(b'a', r.assignments.then_some(1));
    let inc = r.incident;
    opt(b'x', inc.map(|v| v.x.to_bits()));
    opt(b'y', inc.map(|v| v.y.to_bits()));
    opt(b'z', inc.map(|v| v.z.to_bits()));
    out
}

/// Runs CPU-bound work on the blocking pool; a panic in it becomes a 500.
pub async fn run_blocking<T, F>(work: F) -> Result<T, ApiError>
where
    F: FnOnce() -> Result<T, ApiError> + Send + 'static,
    T: Send + 'static,
{
    match tokio::task::spawn_blocking(work).await {
        Ok(result) => result,
        Err(join) => {
            let detail = if join.is_panic() {
                super::error::panic_message(&*join.into_panic()).to_string()
            } else {
                "blocking task cancelled".to_string()
            };
            Err(ApiError::internal(format!("worker panicked: {detail}")))
        }
    }
}

/// `POST /v1/lenses`: a mesh in the body → the `fit` JSON.
///
/// The fit runs on the blocking pool holding its admission and its running slot, so
/// `/healthz` counts it until it really ends; it checks a deadline (the request
/// timeout) and a cancel flag set when the request goes away (timeout, client gone)
/// between its stages and inside the lens-domain search, so abandoned work stops soon
/// and frees its slot.
pub async fn fit_lenses(
    State(app): State<Arc<AppState>>,
    FitTicket(ticket): FitTicket,
    FitParams(request, output): FitParams,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let stop = RequestStop::new(app.limits.request_timeout);
    let content_type =
        match headers.get(header::CONTENT_TYPE) {
            None => None,
            Some(v) => Some(v.to_str().map_err(|_| {
                ApiError::unsupported("the Content-Type header is not readable text")
            })?),
        };
    let body = read_body(
        body,
        app.limits.max_body_bytes,
        app.limits.body_timeout,
        &app.bodies,
    )
    .await?;
    let bytes = body.bytes.clone();
    let format = Format::detect(content_type, &bytes)?;
    if let FitOutput::Preview { width, height } = output
        && u64::from(width) * u64::from(height) > app.limits.max_pixels
    {
        return Err(ApiError::from(Error::TooLarge {
            what: "pixels",
            got: u64::from(width) * u64::from(height),
            limit: app.limits.max_pixels,
        }));
    }
    let key = app
        .cache
        .key(&[&fit_key_parts(format, &request), &output.key(), &bytes]);
    let load_limits = LoadLimits {
        max_vertices: app.limits.max_vertices,
        max_triangles: app.limits.max_triangles,
    };
    let interrupt = stop.interrupt();
    let (json, lookup) = app
        .cache
        .get_or_try_insert(key, || async move {
            let (slot, ticket) = ticket.run().await?;
            run_blocking(move || {
                let _held = (slot, ticket, body);
                interrupt.check()?;
                answer(&bytes, format, request, output, &load_limits, &interrupt).map(Bytes::from)
            })
            .await
        })
        .await?;
    let cache = match lookup {
        Lookup::Hit => "hit",
        Lookup::Miss => "miss",
    };
    Ok((
        [
            (
                header::CONTENT_TYPE,
                HeaderValue::from_static(output.content_type()),
            ),
            (
                header::HeaderName::from_static(CACHE_HEADER),
                HeaderValue::from_static(cache),
            ),
        ],
        json,
    )
        .into_response())
}

/// The answer of `POST /v1/lenses` for one output, on the blocking pool.
fn answer(
    bytes: &[u8],
    format: Format,
    request: FitRequest,
    output: FitOutput,
    limits: &LoadLimits,
    stop: &Interrupt,
) -> Result<Vec<u8>, ApiError> {
    use crate::api::gltf::{self, Container, Resources};
    let gltf_input = matches!(format, Format::Gltf | Format::Glb);
    if output == FitOutput::Gltf && gltf_input {
        let written = gltf::write_lenses(
            bytes,
            Resources::NONE,
            &request,
            Container::Glb,
            limits,
            stop,
        )?;
        return Ok(written.bytes);
    }
    let mesh = mesh::load_bytes_with(bytes, format, limits)?;
    match output {
        FitOutput::Json => {
            let (response, _) = request.fit_domains_until(&mesh, stop)?;
            serde_json::to_vec(&response)
                .map_err(|e| ApiError::internal(format!("serialising the fit: {e}")))
        }
        FitOutput::Gltf => {
            Ok(gltf::write_mesh_lenses(&mesh, &request, Container::Glb, stop)?.bytes)
        }
        FitOutput::Preview { width, height } => {
            let (_, domains) = request.with_domains().fit_domains_until(&mesh, stop)?;
            let domains = domains.ok_or_else(|| ApiError::internal("a budget gave no domains"))?;
            stop.check()?;
            let frame = render::preview::domain_preview(&mesh, &domains, width, height)?;
            Ok(frame.png()?)
        }
    }
}

/// What a posted scene may ask for, from the server's limits.
pub fn scene_limits(limits: &Limits) -> SceneLimits {
    SceneLimits {
        max_pixels: limits.max_pixels,
        max_spp: 256,
        max_samples: limits.max_pixels.saturating_mul(16),
        max_objects: 256,
        max_triangles: limits.max_triangles,
        max_env_resolution: 1024,
        // 512 MiB of maps at 16 bytes a texel.
        max_env_texels: 1 << 25,
        max_depth: 64,
        max_domains: 256,
    }
}

/// The deadline and cancel flag of one request's work. The flag is set at the deadline
/// (by a timer, so that the library's inner loops need only read the flag) and when
/// this value is dropped, which happens when the request goes away (its future is
/// dropped by the request timeout or a client that hung up): work on the blocking pool
/// then stops instead of finishing an answer nobody will read.
struct RequestStop {
    deadline: Instant,
    cancel: Arc<AtomicBool>,
    timer: tokio::task::JoinHandle<()>,
}

impl RequestStop {
    fn new(budget: std::time::Duration) -> RequestStop {
        let deadline = Instant::now() + budget;
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = cancel.clone();
        let timer = tokio::spawn(async move {
            tokio::time::sleep_until(deadline.into()).await;
            flag.store(true, Ordering::Relaxed);
        });
        RequestStop {
            deadline,
            cancel,
            timer,
        }
    }

    fn interrupt(&self) -> Interrupt {
        Interrupt::new(Some(self.deadline), Some(self.cancel.clone()))
    }
}

impl Drop for RequestStop {
    fn drop(&mut self) {
        self.timer.abort();
        self.cancel.store(true, Ordering::Relaxed);
    }
}

/// What a render-class job is given: the request's body, the server's scene limits, and
/// the deadline and cancel flag its work stops on.
struct RenderJob {
    bytes: Bytes,
    limits: SceneLimits,
    deadline: std::time::Instant,
    cancel: Arc<std::sync::atomic::AtomicBool>,
}

/// A render-class job (`POST /v1/render`, `POST /v1/trade`): the JSON body read, a render
/// slot taken, then `work` run on the render pool under the render timeout, holding its
/// admission and slot until it ends, and stopped when the request goes away. An
/// [`Error::Interrupted`] from it is the 503 saying that the `what` did not finish in
/// time.
async fn render_job<T, F>(
    app: Arc<AppState>,
    ticket: Ticket,
    headers: &HeaderMap,
    body: Body,
    what: &'static str,
    work: F,
) -> Result<T, ApiError>
where
    F: FnOnce(RenderJob) -> Result<T, Error> + Send + 'static,
    T: Send + 'static,
{
    require_json(headers)?;
    let body = read_body(
        body,
        app.limits.max_body_bytes,
        app.limits.body_timeout,
        &app.bodies,
    )
    .await?;
    let (slot, ticket) = ticket.run().await?;
    let budget = app.limits.render_timeout;
    let stop = RequestStop::new(budget);
    let job = RenderJob {
        bytes: body.bytes,
        limits: scene_limits(&app.limits),
        deadline: stop.deadline,
        cancel: stop.cancel.clone(),
    };
    let result = run_blocking(move || {
        let _held = (slot, ticket);
        let done = match &app.render_pool {
            Some(pool) => pool.install(|| work(job)),
            None => work(job),
        };
        done.map_err(|e| match e {
            Error::Interrupted(_) => ApiError::unavailable(format!(
                "the {what} did not finish within its time limit of {} ms",
                budget.as_millis()
            )),
            e => e.into(),
        })
    })
    .await;
    drop(stop);
    result
}

/// `POST /v1/render`: the scene JSON → PNG. File references in the scene are refused.
///
/// The whole render, parsing and preparation included, runs under the render timeout
/// and stops when the request goes away, holding its admission and slot until then.
pub async fn render_scene(
    State(app): State<Arc<AppState>>,
    RenderTicket(ticket): RenderTicket,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let (png, auto) = render_job(app, ticket, &headers, body, "render", |job| {
        let options = RenderOptions {
            deadline: Some(job.deadline),
            cancel: Some(job.cancel),
            ..RenderOptions::default()
        };
        let scene = Scene::from_json(&job.bytes, &job.limits, &RefuseFiles)?;
        let prepared = render::Prepared::new(&scene, &options)?;
        let frame = prepared.render(&options)?;
        let auto = prepared
            .auto_plan()
            .map(|plan| crate::api::auto::AutoReport::new(plan, frame.samples));
        Ok((frame.png()?, auto))
    })
    .await?;
    let mut response = (
        [(header::CONTENT_TYPE, HeaderValue::from_static("image/png"))],
        png,
    )
        .into_response();
    if let Some(value) = auto.and_then(|a| HeaderValue::from_str(&a.header_value()).ok()) {
        response.headers_mut().insert(AUTO_HEADER, value);
    }
    Ok(response)
}

/// The response header of `POST /v1/render` under `"refraction": "auto"`: what it chose
/// per lens domain and the share of samples it traced exactly
/// ([`crate::api::auto::AutoReport::header_value`]).
pub const AUTO_HEADER: header::HeaderName = header::HeaderName::from_static("x-lensfit-auto");

/// `POST /v1/trade` query parameters.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct TradeQuery {
    runs: Option<u32>,
    reference_spp: Option<u32>,
}

/// The most timed runs a configuration may ask for over HTTP.
pub const MAX_TRADE_RUNS: u32 = 3;
/// The most samples per pixel the reference of a trade may ask for over HTTP.
pub const MAX_TRADE_REFERENCE_SPP: u32 = 64;
/// The reference's samples per pixel over HTTP unless the query says otherwise.
pub const DEFAULT_TRADE_REFERENCE_SPP: u32 = 16;

/// The validated `POST /v1/trade` query: `runs` (1 to [`MAX_TRADE_RUNS`], default 1) and
/// `reference_spp` (1 to [`MAX_TRADE_REFERENCE_SPP`], default
/// [`DEFAULT_TRADE_REFERENCE_SPP`]).
#[derive(Debug)]
pub struct TradeParams {
    runs: u32,
    reference_spp: u32,
}

impl<S: Send + Sync> FromRequestParts<S> for TradeParams {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<TradeParams, ApiError> {
        let Query(q) = Query::<TradeQuery>::try_from_uri(&parts.uri)
            .map_err(|e| ApiError::bad_request(format!("invalid query: {}", e.body_text())))?;
        let bounded = |name: &str, v: Option<u32>, default: u32, max: u32| match v {
            None => Ok(default),
            Some(v) if (1..=max).contains(&v) => Ok(v),
            Some(v) => Err(ApiError::bad_request(format!(
                "invalid {name}: must be 1..={max}, got {v}"
            ))),
        };
        Ok(TradeParams {
            runs: bounded("runs", q.runs, 1, MAX_TRADE_RUNS)?,
            reference_spp: bounded(
                "reference_spp",
                q.reference_spp,
                DEFAULT_TRADE_REFERENCE_SPP,
                MAX_TRADE_REFERENCE_SPP,
            )?,
        })
    }
}

/// What a limit on a trade's samples is called in its 413.
pub const TRADE_SAMPLES: &str = "samples of the trade (width × height × spp over every configuration and run, and the reference)";

/// What a limit on the pixels a trade keeps is called in its 413.
pub const TRADE_PIXELS: &str =
    "pixels of the trade (width × height over every configuration and the reference)";

/// `POST /v1/trade`: the scene JSON → the `lensfit trade` report, its two PNGs base64 in
/// it. Admitted, timed and shed as a render (the same gate, the render timeout, 503s);
/// the samples of all its renders together are held to one render's sample limit, and
/// the pixels of the images it keeps to one render's pixel limit (413).
pub async fn trade_scene(
    State(app): State<Arc<AppState>>,
    RenderTicket(ticket): RenderTicket,
    params: TradeParams,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    use base64::Engine as _;
    let report = render_job(app, ticket, &headers, body, "trade", move |job| {
        let limits = &job.limits;
        let options = crate::trade::TradeOptions {
            runs: params.runs,
            reference_spp: params.reference_spp,
            deadline: Some(job.deadline),
            cancel: Some(job.cancel),
            ..crate::trade::TradeOptions::default()
        };
        let scene = Scene::from_json(&job.bytes, limits, &RefuseFiles)?;
        let samples = crate::trade::samples(&scene, &options);
        if samples > limits.max_samples {
            return Err(Error::TooLarge {
                what: TRADE_SAMPLES,
                got: samples,
                limit: limits.max_samples,
            });
        }
        // The trade keeps every configuration's image and error map for its sheet:
        // together they may hold no more pixels than one render may have.
        let (configs, _) = crate::trade::configurations(&scene);
        let held = u64::from(scene.camera().width)
            .saturating_mul(u64::from(scene.camera().height))
            .saturating_mul(configs.len() as u64 + 1);
        if held > limits.max_pixels {
            return Err(Error::TooLarge {
                what: TRADE_PIXELS,
                got: held,
                limit: limits.max_pixels,
            });
        }
        let trade = crate::trade::run(&scene, limits, &options)?;
        let b64 = base64::engine::general_purpose::STANDARD;
        let mut report = crate::api::trade::TradeReport::from(&trade.report);
        report.tradeoff_png = Some(b64.encode(crate::trade::plot::tradeoff_png(&trade.report)?));
        report.sheet_png =
            Some(b64.encode(crate::trade::plot::sheet_png(&trade.report, &trade.images)?));
        Ok(report)
    })
    .await?;
    let json = serde_json::to_vec(&report)
        .map_err(|e| ApiError::internal(format!("serialising the trade: {e}")))?;
    Ok((
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        )],
        json,
    )
        .into_response())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Vec3;

    #[test]
    fn key_parts_tell_parameters_apart() {
        let base = FitRequest::default();
        let variants = [
            FitRequest {
                ior: Some(1.5),
                ..base
            },
            FitRequest {
                tolerance: Some(1.5),
                ..base
            },
            FitRequest {
                max_domains: Some(2),
                ..base
            },
            FitRequest {
                incident: Some(Vec3::new(0.0, 0.0, 1.0)),
                ..base
            },
            FitRequest {
                incident: Some(Vec3::new(0.0, 1.0, 0.0)),
                ..base
            },
        ];
        let mut seen = vec![fit_key_parts(Format::Obj, &base)];
        seen.push(fit_key_parts(Format::Ply, &base));
        for v in &variants {
            seen.push(fit_key_parts(Format::Obj, v));
        }
        for (i, a) in seen.iter().enumerate() {
            for b in &seen[i + 1..] {
                assert_ne!(a, b);
            }
        }
    }

    #[tokio::test]
    async fn a_panicking_worker_is_a_500() {
        let err = run_blocking::<(), _>(|| panic!("boom at the worker"))
            .await
            .unwrap_err();
        assert_eq!(err.status().as_u16(), 500);
        assert_eq!(err.message(), "internal server error");
        let response = err.into_response();
        let detail = response
            .extensions()
            .get::<super::super::error::ErrorDetail>();
        assert!(detail.is_some_and(|d| d.0.contains("boom at the worker")));
    }
}
