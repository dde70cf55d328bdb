//! The HTTP service: a thin axum layer that parses requests, calls the library and
//! serialises its answers.
//!
//! Routes (documented by the repository's `openapi.yaml`, served at `/openapi.yaml`):
//! `POST /v1/lenses` (a mesh → the `fit` JSON, the GLB with its lenses, or the domain
//! preview), `POST /v1/render` (a scene → PNG), `POST /v1/trade` (a scene → the `lensfit trade`
//! report), `GET /healthz`, `GET /openapi.yaml`, and
//! `GET /` (with `/page.js`, `/page.css`): the web page for a person, embedded.
//!
//! Owns: the router and its layers ([`app`]), the error shape ([`error`]), the body
//! and query extractors ([`extract`]), the limits and load-shedding gates
//! ([`limits`]), the fit cache ([`cache`]), and the process around it ([`serve`],
//! [`run`]: binding, signals, graceful shutdown). It holds no geometry or optics:
//! parsing, fitting and rendering are the library's, reached through
//! [`crate::mesh`], [`crate::fit`], [`crate::api`] and [`crate::render`].
//!
//! Layers, outermost first: request log (one line per request with status and
//! duration) → error normaliser (every error response gets the JSON shape) → panic
//! catcher (500 in JSON; the server stays up) → request timeout (503, so graceful
//! shutdown cannot hang) → body limit (413) → routes. CPU-bound work runs on the
//! blocking pool behind bounded [`limits::Gate`]s that answer 503 rather than queue
//! without bound.

pub mod cache;
pub mod conn;
pub mod error;
pub mod extract;
pub mod handlers;
pub mod limits;

use std::any::Any;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::body::{Body, Bytes, HttpBody};
use axum::extract::{DefaultBodyLimit, State};
use axum::http::{HeaderValue, Request, StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde::Serialize;
use tokio::net::{TcpListener, TcpStream};
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;
use tracing::Span;

pub use cache::FitCache;
pub use error::ApiError;
pub use limits::{Gate, Limits};

/// The OpenAPI 3.1 description of this service, as committed in the repository.
pub const OPENAPI_YAML: &str = include_str!("../../openapi.yaml");

/// The web page at `/` (`src/server/page/`), embedded: the service needs no other file
/// and the page loads nothing from elsewhere.
const PAGE_HTML: &str = include_str!("page/index.html");
const PAGE_JS: &str = include_str!("page/page.js");
const PAGE_CSS: &str = include_str!("page/page.css");

/// Everything the service is configured with. `Default` gives the built-in defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct ServerConfig {
    /// Address to listen on.
    pub addr: SocketAddr,
    /// Request, mesh, image and concurrency limits.
    pub limits: Limits,
    /// Bytes of fit answers kept in the cache (0 disables it).
    pub cache_bytes: usize,
    /// Async worker threads and the size of the CPU thread pool; `None` = one per core.
    pub threads: Option<usize>,
    /// How long shutdown waits for requests in flight before it gives up on them.
    pub shutdown_grace: Duration,
}

impl Default for ServerConfig {
    fn default() -> ServerConfig {
        ServerConfig {
            addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            limits: Limits::default(),
            cache_bytes: 64 << 20,
            threads: None,
            shutdown_grace: Duration::from_secs(5),
        }
    }
}

/// Shared state of the handlers.
#[derive(Debug)]
pub struct AppState {
    limits: Limits,
    cache: FitCache,
    fits: Gate,
    renders: Gate,
    bodies: extract::BodyBudget,
    /// The renders' own thread pool (`None`: it could not be built; the global pool serves).
    render_pool: Option<rayon::ThreadPool>,
}

impl AppState {
    /// State for `config`.
    pub fn new(config: &ServerConfig) -> AppState {
        let l = &config.limits;
        AppState {
            limits: l.clone(),
            cache: FitCache::new(config.cache_bytes),
            fits: Gate::new("fits", l.max_fits, l.fit_queue),
            renders: Gate::new("renders", l.max_renders, l.render_queue),
            bodies: extract::BodyBudget::new(l.max_held_bytes),
            render_pool: rayon::ThreadPoolBuilder::new()
                .num_threads(l.render_threads.max(1))
                .thread_name(|i| format!("lensfit-render-{i}"))
                .build()
                .map_err(|err| tracing::warn!(%err, "no render thread pool; renders share the global one"))
                .ok(),
        }
    }
}

type Shared = Arc<AppState>;

/// The service's router with all its layers, for [`serve`] or for driving in tests
/// without a socket (`tower::ServiceExt::oneshot`).
pub fn app(config: &ServerConfig) -> Router {
    let state = Arc::new(AppState::new(config));
    let routes = Router::new()
        .route("/healthz", get(healthz))
        .route("/openapi.yaml", get(openapi))
        .route("/", get(|| page(PAGE_HTML, "text/html; charset=utf-8")))
        .route(
            "/page.js",
            get(|| page(PAGE_JS, "text/javascript; charset=utf-8")),
        )
        .route(
            "/page.css",
            get(|| page(PAGE_CSS, "text/css; charset=utf-8")),
        )
        .route("/v1/lenses", post(handlers::fit_lenses))
        .route("/v1/render", post(handlers::render_scene))
        .route("/v1/trade", post(handlers::trade_scene))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .with_state(state);
    with_layers(routes, &config.limits)
}

/// Wraps routes in the service's layers (see the module docs for their order).
fn with_layers(routes: Router, limits: &Limits) -> Router {
    let middleware = ServiceBuilder::new()
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|req: &Request<Body>| {
                    tracing::info_span!("http", method = %req.method(), path = %req.uri().path())
                })
                .on_request(())
                .on_response(log_response)
                .on_failure(()),
        )
        .layer(axum::middleware::map_response_with_state(
            limits.clone(),
            normalise_error,
        ))
        .layer(CatchPanicLayer::custom(panic_response))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::SERVICE_UNAVAILABLE,
            limits.request_timeout,
        ))
        .layer(RequestBodyLimitLayer::new(limits.max_body_bytes))
        .layer(DefaultBodyLimit::disable());
    routes.layer(middleware)
}

/// The request log: one line per request with status and duration, plus the
/// server-side detail of a 5xx.
fn log_response(response: &Response, latency: Duration, _span: &Span) {
    let status = response.status().as_u16();
    let ms = latency.as_secs_f64() * 1e3;
    match response.extensions().get::<error::ErrorDetail>() {
        Some(detail) => tracing::error!(status, ms, detail = %detail.0, "request failed"),
        None => tracing::info!(status, ms, "request"),
    }
}

/// Gives every error response the JSON error shape, whichever layer produced it
/// (the body limit's 413, the timeout's 503, …). Our own errors pass unchanged.
async fn normalise_error<B>(State(limits): State<Limits>, response: Response<B>) -> Response
where
    B: HttpBody<Data = Bytes> + Send + 'static,
    B::Error: Into<axum::BoxError>,
{
    let response = response.map(Body::new);
    let status = response.status();
    let is_json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return response;
    }
    let message = match status {
        StatusCode::PAYLOAD_TOO_LARGE => format!(
            "request body is larger than the limit of {} bytes",
            limits.max_body_bytes
        ),
        StatusCode::SERVICE_UNAVAILABLE => format!(
            "the request took longer than the limit of {} ms",
            limits.request_timeout.as_millis()
        ),
        _ => status.canonical_reason().unwrap_or("error").to_string(),
    };
    let (mut parts, _) = response.into_parts();
    parts.headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    if status == StatusCode::SERVICE_UNAVAILABLE {
        parts
            .headers
            .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
    }
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(parts, Body::from(error::error_body(status, &message)))
}

/// A panic that escaped a handler: 500 in JSON, detail to the log.
fn panic_response(err: Box<dyn Any + Send + 'static>) -> Response {
    let detail = error::panic_message(&*err);
    ApiError::internal(format!("handler panicked: {detail}")).into_response()
}

async fn not_found(uri: Uri) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        format!("no route for {}", uri.path()),
    )
}

async fn method_not_allowed() -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method not allowed on this route",
    )
}

#[derive(Serialize)]
struct Health {
    status: &'static str,
    version: &'static str,
    fits_in_flight: usize,
    fits_running: usize,
    renders_in_flight: usize,
    renders_running: usize,
    cache: CacheHealth,
}

#[derive(Serialize)]
struct CacheHealth {
    entries: usize,
    bytes: usize,
    hits: u64,
    misses: u64,
    waiting: usize,
}

async fn healthz(State(app): State<Shared>) -> Response {
    let c = app.cache.stats();
    let body = Health {
        status: "ok",
        version: env!("CARGO_PKG_VERSION"),
        fits_in_flight: app.fits.in_flight(),
        fits_running: app.fits.running(),
        renders_in_flight: app.renders.in_flight(),
        renders_running: app.renders.running(),
        cache: CacheHealth {
            entries: c.entries,
            bytes: c.bytes,
            hits: c.hits,
            misses: c.misses,
            waiting: c.waiting,
        },
    };
    axum::Json(body).into_response()
}

/// One of the page's files. `no-cache`: a browser asks again (a 200 of a few KiB), so
/// a new binary's page is never mixed with an old one's script.
async fn page(body: &'static str, content_type: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
            (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
        ],
        body,
    )
        .into_response()
}

async fn openapi() -> Response {
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/yaml"),
        )],
        OPENAPI_YAML,
    )
        .into_response()
}

/// Serves `config` on `listener` until `shutdown` resolves, then stops accepting,
/// lets requests in flight finish for up to [`ServerConfig::shutdown_grace`], and
/// returns.
///
/// At most [`Limits::max_connections`] connections are served at once (more wait in the
/// listen backlog, so the process keeps descriptors to spare); each is HTTP/1.1 with
/// keep-alive, closed when a request's headers take longer than
/// [`Limits::header_timeout`] to arrive, and answers hyper makes by itself get the
/// JSON error body ([`conn::JsonErrors`]).
pub async fn serve(
    listener: TcpListener,
    config: &ServerConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    use hyper_util::rt::{TokioIo, TokioTimer};
    use hyper_util::service::TowerToHyperService;

    let router = app(config);
    let limits = config.limits.clone();
    let grace = config.shutdown_grace;
    let (tx, rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        shutdown.await;
        tracing::info!("shutting down");
        let _ = tx.send(true);
    });
    let slots = Arc::new(tokio::sync::Semaphore::new(limits.max_connections.max(1)));
    let mut connections = tokio::task::JoinSet::new();
    let mut stop = rx.clone();
    loop {
        let permit = tokio::select! {
            p = slots.clone().acquire_owned() => match p {
                Ok(p) => p,
                Err(_) => break,
            },
            () = stopped(&mut stop) => break,
        };
        let stream = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => stream,
                Err(err) => {
                    // Out of descriptors or a connection reset before it was accepted:
                    // wait a little rather than spin, and go on.
                    tracing::warn!(%err, "cannot accept a connection");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = stopped(&mut stop) => break,
        };
        let _ = stream.set_nodelay(true);
        let (stream, lingering) = match for_lingering_close(stream) {
            Ok(pair) => pair,
            Err(err) => {
                tracing::warn!(%err, "cannot set up a connection");
                continue;
            }
        };
        let service = TowerToHyperService::new(router.clone());
        let mut builder = hyper::server::conn::http1::Builder::new();
        builder
            .timer(TokioTimer::new())
            .header_read_timeout(limits.header_timeout)
            // Headers past 128 KiB are refused (431) rather than buffered.
            .max_buf_size(128 << 10);
        let conn = builder.serve_connection(TokioIo::new(conn::JsonErrors::new(stream)), service);
        let mut stop = rx.clone();
        connections.spawn(async move {
            let _permit = permit;
            let mut conn = std::pin::pin!(conn);
            tokio::select! {
                _ = conn.as_mut() => {}
                () = stopped(&mut stop) => {
                    // Finish the request in flight, if any, then close.
                    conn.as_mut().graceful_shutdown();
                    let _ = conn.await;
                }
            }
            linger(lingering, &mut stop).await;
        });
        while connections.try_join_next().is_some() {}
    }
    drop(listener);
    let drain = async { while connections.join_next().await.is_some() {} };
    if tokio::time::timeout(grace, drain).await.is_err() {
        tracing::warn!(
            grace_s = grace.as_secs_f64(),
            "requests still in flight after the grace period; stopping anyway"
        );
        connections.abort_all();
    }
    Ok(())
}

/// The longest a connection is read from after the server has closed its side, and
/// the longest it may send nothing meanwhile.
const LINGER: Duration = Duration::from_secs(5);
const LINGER_IDLE: Duration = Duration::from_secs(1);

/// `stream` as two handles on the one socket: one for hyper, one that keeps the socket
/// open after hyper is done with it, for [`linger`].
fn for_lingering_close(stream: TcpStream) -> std::io::Result<(TcpStream, TcpStream)> {
    let stream = stream.into_std()?;
    let kept = stream.try_clone()?;
    Ok((TcpStream::from_std(stream)?, TcpStream::from_std(kept)?))
}

/// Reads and discards what the client still sends once the server has answered and
/// closed its side, until the client closes too, sends nothing for [`LINGER_IDLE`],
/// [`LINGER`] has passed or the server stops; then closes.
///
/// An answer given before the request's body was read (413, 408, 503 for the bodies
/// held) is followed at once by a close. Had the socket been closed with the rest of
/// the body unread, the kernel would reset the connection while the client is still
/// sending, and the client would lose the answer (a broken pipe instead of the 503,
/// for most of 40 clients sending 28 MiB at once); this is nginx's lingering close.
async fn linger(mut stream: TcpStream, stop: &mut tokio::sync::watch::Receiver<bool>) {
    if *stop.borrow() {
        return;
    }
    // Says the server is done, if hyper did not (it does not on every error path).
    let _ = std::future::poll_fn(|cx| {
        tokio::io::AsyncWrite::poll_shutdown(std::pin::Pin::new(&mut stream), cx)
    })
    .await;
    let mut buf = [0u8; 16 << 10];
    let drain = async {
        loop {
            match tokio::time::timeout(LINGER_IDLE, stream.readable()).await {
                Ok(Ok(())) => {}
                Ok(Err(_)) | Err(_) => return,
            }
            match stream.try_read(&mut buf) {
                Ok(0) => return,
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(_) => return,
            }
        }
    };
    tokio::select! {
        _ = tokio::time::timeout(LINGER, drain) => {}
        () = stopped(stop) => {}
    }
}

/// Resolves once `stop` holds `true` (or its sender is gone).
async fn stopped(stop: &mut tokio::sync::watch::Receiver<bool>) {
    let _ = stop.wait_for(|s| *s).await;
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(err) = tokio::signal::ctrl_c().await {
            tracing::error!(%err, "cannot listen for Ctrl-C");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(err) => {
                tracing::error!(%err, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
}

/// Runs the service in the foreground: builds the runtime, binds
/// [`ServerConfig::addr`], prints `lensfit listening on http://ADDR` to stderr, and
/// serves until SIGINT or SIGTERM.
pub fn run(config: &ServerConfig) -> std::io::Result<()> {
    let threads = config
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()))
        .max(1);
    // The CPU pool the library's parallel loops use; already built is fine.
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global();
    let blocking = config.limits.max_fits + config.limits.max_renders + 4;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(threads)
        .max_blocking_threads(blocking)
        .enable_all()
        .build()?;
    let result = runtime.block_on(async {
        let listener = TcpListener::bind(config.addr).await.map_err(|err| {
            std::io::Error::new(
                err.kind(),
                format!("cannot listen on {}: {err}", config.addr),
            )
        })?;
        let addr = listener.local_addr()?;
        eprintln!("lensfit listening on http://{addr}");
        serve(listener, config, shutdown_signal()).await
    });
    // Work cut off by the grace period has been cancelled; do not wait on it again.
    runtime.shutdown_timeout(Duration::from_secs(1));
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use http_body_util::BodyExt;
    use tower::ServiceExt;

    async fn send(router: &Router, path: &str) -> (StatusCode, serde_json::Value, Response) {
        let req = Request::builder().uri(path).body(Body::empty()).unwrap();
        let response = router.clone().oneshot(req).await.unwrap();
        let status = response.status();
        let (parts, body) = response.into_parts();
        let bytes = body.collect().await.unwrap().to_bytes();
        let json = serde_json::from_slice(&bytes).unwrap_or(serde_json::Value::Null);
        (status, json, Response::from_parts(parts, Body::empty()))
    }

    async fn boom() -> &'static str {
        panic!("boom in a handler")
    }

    #[tokio::test]
    async fn a_panic_is_a_json_500_and_the_service_stays_up() {
        let routes = Router::new()
            .route("/boom", get(boom))
            .route("/ok", get(|| async { "fine" }));
        let router = with_layers(routes, &Limits::default());
        let (status, json, response) = send(&router, "/boom").await;
        assert_eq!(status, StatusCode::INTERNAL_SERVER_ERROR);
        assert_eq!(json["error"]["code"], "internal");
        assert_eq!(json["error"]["message"], "internal server error");
        let detail = response.extensions().get::<error::ErrorDetail>();
        assert!(detail.is_some_and(|d| d.0.contains("boom in a handler")));
        let (status, _, _) = send(&router, "/ok").await;
        assert_eq!(status, StatusCode::OK);
    }

    #[tokio::test]
    async fn errors_from_layers_get_the_json_shape() {
        // A 413 produced by the body-limit layer, and a 503 by the timeout layer.
        let limits = Limits {
            max_body_bytes: 8,
            request_timeout: Duration::from_millis(20),
            ..Limits::default()
        };
        let routes = Router::new()
            .route("/echo", post(|body: Bytes| async move { body }))
            .route(
                "/slow",
                get(|| async {
                    tokio::time::sleep(Duration::from_secs(5)).await;
                    "late"
                }),
            );
        let router = with_layers(routes, &limits);
        let req = Request::builder()
            .method("POST")
            .uri("/echo")
            .header(header::CONTENT_LENGTH, "100")
            .body(Body::from(vec![0u8; 100]))
            .unwrap();
        let response = router.clone().oneshot(req).await.unwrap();
        assert_eq!(response.status(), StatusCode::PAYLOAD_TOO_LARGE);
        let bytes = response.into_body().collect().await.unwrap().to_bytes();
        let json: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(json["error"]["code"], "payload_too_large");
        assert_eq!(
            json["error"]["message"],
            "request body is larger than the limit of 8 bytes"
        );
        let (status, json, response) = send(&router, "/slow").await;
        assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(json["error"]["code"], "unavailable");
        assert!(json["error"]["message"].as_str().unwrap().contains("20 ms"));
        assert_eq!(response.headers()[header::RETRY_AFTER], "1");
    }
}
