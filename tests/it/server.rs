//! The HTTP service, tested over real loopback sockets: the server runs in-process on an
//! ephemeral port (and, once, as the `lensfit` binary), and every response is checked
//! against `openapi.yaml` by [`spec::Spec`].

mod faults;
mod spec;

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::http::{HeaderMap, Method, Request, header};
use http_body_util::{BodyExt, Full};
use hyper_util::client::legacy::Client;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::TokioExecutor;
use lensfit::mesh::r#gen::{self, LensSpec};
use lensfit::mesh::write;
use lensfit::server::{Limits, ServerConfig};
use serde_json::Value;
use tokio::net::{TcpListener, TcpStream};

use spec::Spec;

/// The lens the tests fit: biconvex, exactly representable by the fitter's model.
const LENS: LensSpec = LensSpec {
    rho1: 0.5,
    rho2: -0.25,
    thickness: 0.6,
    aperture: 1.0,
};

fn lens_mesh(rings: u32, segments: u32) -> lensfit::mesh::Mesh {
    r#gen::lens(&LENS, rings, segments).expect("the test lens tessellates")
}

fn lens_obj() -> String {
    write::write_obj(&lens_mesh(8, 16))
}

/// A server running in this process on an ephemeral loopback port.
struct TestServer {
    api: Api,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
}

/// A client of one server (cheap to clone into tasks).
#[derive(Clone)]
struct Api {
    addr: SocketAddr,
    client: Client<HttpConnector, Full<Bytes>>,
}

impl std::ops::Deref for TestServer {
    type Target = Api;
    fn deref(&self) -> &Api {
        &self.api
    }
}

/// A response, read whole.
struct Reply {
    status: u16,
    headers: HeaderMap,
    body: Bytes,
}

impl Reply {
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "status {}: body is not JSON ({e}): {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    /// `(code, message)` of a JSON error body.
    fn error(&self) -> (String, String) {
        let v = self.json();
        let code = v["error"]["code"].as_str().unwrap_or_default().to_string();
        let message = v["error"]["message"]
            .as_str()
            .unwrap_or_default()
            .to_string();
        assert!(
            !code.is_empty() && !message.is_empty(),
            "not an error body: {v}"
        );
        (code, message)
    }

    fn header(&self, name: &str) -> Option<&str> {
        self.headers.get(name).and_then(|v| v.to_str().ok())
    }
}

fn test_config() -> ServerConfig {
    ServerConfig {
        addr: SocketAddr::from(([127, 0, 0, 1], 0)),
        limits: Limits {
            max_body_bytes: 4 << 20,
            max_triangles: 200_000,
            max_vertices: 200_000,
            max_pixels: 512 * 512,
            render_timeout: Duration::from_secs(20),
            max_renders: 2,
            render_threads: 2,
            render_queue: 4,
            max_fits: 2,
            fit_queue: 64,
            request_timeout: Duration::from_secs(30),
            ..Limits::default()
        },
        cache_bytes: 1 << 20,
        threads: Some(2),
        shutdown_grace: Duration::from_secs(2),
    }
}

impl TestServer {
    async fn start(config: ServerConfig) -> TestServer {
        let listener = TcpListener::bind(config.addr).await.expect("bind loopback");
        let addr = listener.local_addr().expect("local address");
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            lensfit::server::serve(listener, &config, async {
                let _ = rx.await;
            })
            .await
        });
        let client = Client::builder(TokioExecutor::new()).build_http();
        TestServer {
            api: Api { addr, client },
            stop: Some(tx),
            task,
        }
    }

    /// Stops the server and waits for `serve` to return. The 20 s is a liveness guard
    /// against a hang (ten times the test config's shutdown grace), not a speed claim.
    async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        let result = tokio::time::timeout(Duration::from_secs(20), &mut self.task)
            .await
            .expect("serve returns after shutdown");
        result.expect("serve task").expect("serve result");
    }
}

impl Api {
    /// Sends a request and reads the whole answer; checks it against the spec when the
    /// route is one the spec declares.
    async fn call(
        &self,
        method: Method,
        path_and_query: &str,
        content_type: Option<&str>,
        body: impl Into<Bytes>,
    ) -> Reply {
        let mut req = Request::builder()
            .method(method.clone())
            .uri(format!("http://{}{}", self.addr, path_and_query));
        if let Some(ct) = content_type {
            req = req.header(header::CONTENT_TYPE, ct);
        }
        let req = req.body(Full::new(body.into())).expect("a valid request");
        let response = self.client.request(req).await.expect("the server answers");
        let status = response.status().as_u16();
        let headers = response.headers().clone();
        let body = response
            .into_body()
            .collect()
            .await
            .expect("a whole body")
            .to_bytes();
        let path = path_and_query.split('?').next().unwrap_or_default();
        let spec = Spec::get();
        if spec.operation(method.as_str(), path).is_some() {
            if let Err(e) = spec.check_response(method.as_str(), path, status, &headers, &body) {
                panic!(
                    "response disagrees with openapi.yaml: {e}\nbody: {}",
                    String::from_utf8_lossy(&body[..body.len().min(2000)])
                );
            }
        }
        Reply {
            status,
            headers,
            body,
        }
    }

    async fn fit(&self, query: &str, content_type: &str, body: impl Into<Bytes>) -> Reply {
        self.call(
            Method::POST,
            &format!("/v1/lenses{query}"),
            Some(content_type),
            body,
        )
        .await
    }

    async fn health(&self) -> Value {
        let r = self.call(Method::GET, "/healthz", None, Bytes::new()).await;
        assert_eq!(r.status, 200);
        r.json()
    }

    /// The server still answers `/healthz` and fits a good mesh correctly.
    async fn assert_healthy(&self) {
        assert_eq!(self.health().await["status"], "ok");
        let r = self.fit("", "model/obj", lens_obj()).await;
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert_lens(&r.json());
    }
}

/// The fit of [`LENS`]: its curvatures and thickness, recovered to the fitter's precision
/// on exact sphere points (1e-6 relative, far above the 1e-9 the fitter reaches).
fn assert_lens(fit: &Value) {
    let lens = &fit["domains"][0]["lens"];
    let close = |got: &Value, want: f64| {
        let got = got.as_f64().unwrap_or(f64::NAN);
        assert!(
            (got - want).abs() <= 1e-6 * want.abs().max(1.0),
            "got {got}, want {want}"
        );
    };
    close(&lens["rho1"], LENS.rho1);
    close(&lens["rho2"], LENS.rho2);
    close(&lens["thickness"], LENS.thickness);
    close(&fit["ior"], 1.5);
    assert_eq!(fit["mesh"]["watertight"], true);
}

/// Writes raw bytes to the server and returns the connection (for slow or stuck clients).
/// A write the server cuts short (it may answer and close early) is not an error here.
async fn raw(addr: SocketAddr, bytes: &[u8]) -> TcpStream {
    let s = TcpStream::connect(addr).await.expect("connect");
    let mut rest = bytes;
    while !rest.is_empty() {
        if s.writable().await.is_err() {
            break;
        }
        match s.try_write(rest) {
            Ok(n) => rest = &rest[n..],
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(_) => break,
        }
    }
    s
}

/// Reads an HTTP/1.1 response from a raw connection until the server closes it or the
/// declared body is complete: `(status, body)`. The 20 s deadline is a liveness guard
/// against a server that never answers.
async fn read_raw(s: &TcpStream) -> (u16, String) {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let n = match tokio::time::timeout(left, s.readable()).await {
            Ok(Ok(())) => match s.try_read(&mut chunk) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => continue,
                Err(_) => 0,
            },
            Ok(Err(_)) | Err(_) => 0,
        };
        if n == 0 {
            break;
        }
        buf.extend_from_slice(&chunk[..n]);
        let text = String::from_utf8_lossy(&buf);
        if let Some((head, body)) = text.split_once("\r\n\r\n") {
            let len = head.lines().find_map(|l| {
                let (k, v) = l.split_once(':')?;
                k.eq_ignore_ascii_case("content-length")
                    .then(|| v.trim().parse::<usize>().ok())?
            });
            if len.is_some_and(|len| body.len() >= len) {
                break;
            }
        }
    }
    let text = String::from_utf8_lossy(&buf).into_owned();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

/// Polls `/healthz` until `pred` holds; the 10 s is a liveness guard against a state
/// that never comes.
async fn wait_for_health(server: &Api, pred: impl Fn(&Value) -> bool) {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let h = server.health().await;
        if pred(&h) {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "health never reached the state: {h}"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// The GLB's JSON with its `BIN` chunk moved into a `data:` URI: a self-contained `.gltf`.
fn glb_to_gltf_json(glb: &[u8]) -> Vec<u8> {
    let u32_at = |i: usize| u32::from_le_bytes(glb[i..i + 4].try_into().unwrap()) as usize;
    let json_len = u32_at(12);
    let json = &glb[20..20 + json_len];
    let bin_start = 20 + json_len;
    let bin_len = u32_at(bin_start);
    let bin = &glb[bin_start + 8..bin_start + 8 + bin_len];
    let mut doc: Value = serde_json::from_slice(json).unwrap();
    doc["buffers"][0]["uri"] = Value::from(format!(
        "data:application/octet-stream;base64,{}",
        base64::Engine::encode(&base64::engine::general_purpose::STANDARD, bin)
    ));
    serde_json::to_vec(&doc).unwrap()
}

/// ASCII PLY of a mesh.
fn ply_ascii(mesh: &lensfit::mesh::Mesh) -> String {
    let mut s = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty double x\nproperty double y\n\
         property double z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.positions().len(),
        mesh.triangles().len()
    );
    for p in mesh.positions() {
        s += &format!("{:e} {:e} {:e}\n", p.x, p.y, p.z);
    }
    for t in mesh.triangles() {
        s += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_spec_are_served() {
    let server = TestServer::start(test_config()).await;
    let h = server.health().await;
    assert_eq!(h["status"], "ok");
    assert_eq!(h["version"], env!("CARGO_PKG_VERSION"));

    let r = server
        .call(Method::GET, "/openapi.yaml", None, Bytes::new())
        .await;
    assert_eq!(r.status, 200);
    assert_eq!(r.body, lensfit::server::OPENAPI_YAML.as_bytes());
    let served = Spec::parse(std::str::from_utf8(&r.body).unwrap()).unwrap();
    assert_eq!(served.doc()["openapi"], "3.1.0");
    // Every operation the spec declares is routed (none answers 404 or 405).
    for (method, path) in served.operations() {
        let method = Method::from_bytes(method.as_bytes()).unwrap();
        let r = server.call(method.clone(), &path, None, Bytes::new()).await;
        assert!(
            r.status != 404 && r.status != 405,
            "{method} {path} is in the spec but not routed ({})",
            r.status
        );
    }
    // The spec's schema for its own body is a check that can fail: a YAML document that
    // is not an OpenAPI 3.1 description (or not YAML at all) is refused.
    let mut yaml = HeaderMap::new();
    yaml.insert(header::CONTENT_TYPE, "application/yaml".parse().unwrap());
    for bad in [
        &b"just text"[..],
        b"openapi: 3.0.3\ninfo: {}\npaths: {}\n",
        b"a: [1",
    ] {
        let checked = served.check_response("GET", "/openapi.yaml", 200, &yaml, bad);
        assert!(checked.is_err(), "{}", String::from_utf8_lossy(bad));
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_routes_and_methods_answer_json() {
    let server = TestServer::start(test_config()).await;
    let r = server
        .call(Method::GET, "/v2/nothing", None, Bytes::new())
        .await;
    assert_eq!(r.status, 404);
    assert_eq!(r.error().0, "not_found");
    let r = server
        .call(Method::GET, "/v1/lenses", None, Bytes::new())
        .await;
    assert_eq!(r.status, 405);
    assert_eq!(r.error().0, "method_not_allowed");
    assert_eq!(r.header("allow"), Some("POST"));
    server.assert_healthy().await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fits_a_lens_in_every_format() {
    let server = TestServer::start(test_config()).await;
    let mesh = lens_mesh(8, 16);
    let obj = write::write_obj(&mesh);
    let glb = write::write_glb(&mesh);
    let bodies: Vec<(&str, Vec<u8>)> = vec![
        ("model/obj", obj.clone().into_bytes()),
        ("text/plain; charset=utf-8", obj.clone().into_bytes()),
        ("model/gltf-binary", glb.clone()),
        ("model/gltf+json", glb_to_gltf_json(&glb)),
        ("model/ply", ply_ascii(&mesh).into_bytes()),
        ("application/octet-stream", glb.clone()),
        ("application/octet-stream", obj.clone().into_bytes()),
    ];
    for (ct, body) in bodies {
        let r = server.fit("", ct, body).await;
        assert_eq!(r.status, 200, "{ct}: {}", String::from_utf8_lossy(&r.body));
        let fit = r.json();
        assert_lens(&fit);
        assert_eq!(fit["mesh"]["triangles"], mesh.triangles().len());
    }
    // Parameters reach the fit: the index, and the incident direction orients the axis.
    let r = server
        .fit("?ior=1.33&incident=0,0,-2", "model/obj", obj.clone())
        .await;
    assert_eq!(r.status, 200);
    let fit = r.json();
    assert_eq!(fit["ior"], 1.33);
    assert_eq!(fit["domains"][0]["lens"]["ior"], 1.33);
    let axis_z = fit["domains"][0]["lens"]["axis"][2].as_f64().unwrap();
    assert!(
        (axis_z + 1.0).abs() < 1e-9,
        "axis must follow the incident light: {axis_z}"
    );
    // The lens met from the other side swaps and negates the curvatures.
    let lens = &fit["domains"][0]["lens"];
    assert!(
        (lens["rho1"].as_f64().unwrap() - 0.25).abs() < 1e-6,
        "{lens}"
    );
    assert!(
        (lens["rho2"].as_f64().unwrap() + 0.5).abs() < 1e-6,
        "{lens}"
    );
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_same_mesh_twice_is_fitted_once() {
    let server = TestServer::start(test_config()).await;
    let obj = lens_obj();
    let first = server
        .fit("?ior=1.5&incident=0,0,1", "model/obj", obj.clone())
        .await;
    assert_eq!(first.status, 200);
    assert_eq!(first.header("x-lensfit-cache"), Some("miss"));
    // Same body, same parameters in another order: the cached answer, byte for byte.
    let second = server
        .fit("?incident=0,0,1&ior=1.5", "model/obj", obj.clone())
        .await;
    assert_eq!(second.header("x-lensfit-cache"), Some("hit"));
    assert_eq!(first.body, second.body);
    let h = server.health().await;
    assert_eq!(
        (h["cache"]["misses"].as_u64(), h["cache"]["hits"].as_u64()),
        (Some(1), Some(1))
    );
    // A parameter that changes the answer, or one more byte of body, is another entry.
    let other = server
        .fit("?ior=1.6&incident=0,0,1", "model/obj", obj.clone())
        .await;
    assert_eq!(other.header("x-lensfit-cache"), Some("miss"));
    assert_eq!(other.json()["ior"], 1.6);
    let longer = server
        .fit("?ior=1.5&incident=0,0,1", "model/obj", obj + "\n")
        .await;
    assert_eq!(longer.header("x-lensfit-cache"), Some("miss"));
    // Concurrent identical requests are computed once.
    let body = write::write_obj(&lens_mesh(12, 24));
    let tasks: Vec<_> = (0..8)
        .map(|_| {
            let (api, body) = (server.api.clone(), body.clone());
            tokio::spawn(async move { api.fit("", "model/obj", body).await })
        })
        .collect();
    let mut replies = Vec::new();
    for t in tasks {
        replies.push(t.await.expect("a fit task"));
    }
    let misses = replies
        .iter()
        .filter(|r| r.header("x-lensfit-cache") == Some("miss"))
        .count();
    assert_eq!(misses, 1);
    assert!(
        replies
            .iter()
            .all(|r| r.status == 200 && r.body == replies[0].body)
    );
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_meshes_and_parameters_are_4xx_naming_the_problem() {
    let server = TestServer::start(test_config()).await;
    let obj = lens_obj();
    let garbage: Vec<u8> = (0..4096u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
    // A glTF whose buffer names a file: refused, never opened.
    let mut gltf: Value =
        serde_json::from_slice(&glb_to_gltf_json(&write::write_glb(&lens_mesh(2, 8)))).unwrap();
    gltf["buffers"][0]["uri"] = "../../../../etc/passwd".into();
    let external = serde_json::to_vec(&gltf).unwrap();
    let cases: Vec<(&str, &str, Vec<u8>, u16, &str)> = vec![
        (
            "",
            "model/obj",
            b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n".to_vec(),
            400,
            "non-finite",
        ),
        (
            "",
            "model/obj",
            format!("{tri}f 1 2 9\n").into_bytes(),
            400,
            "refers to vertex 8",
        ),
        ("", "application/octet-stream", garbage.clone(), 415, ""),
        ("", "model/gltf-binary", garbage.clone(), 400, ""),
        ("", "model/ply", garbage.clone(), 400, ""),
        ("", "model/gltf+json", b"{\"asset\": 12}".to_vec(), 400, ""),
        ("", "model/gltf+json", external, 422, "external reference"),
        (
            "",
            "model/obj",
            format!("mtllib /etc/passwd\n{obj}").into_bytes(),
            200,
            "",
        ),
        ("", "image/png", obj.clone().into_bytes(), 415, "image/png"),
        ("", "model/obj", Vec::new(), 422, ""),
        (
            "",
            "model/obj",
            format!("{tri}f 1 2 3\n").into_bytes(),
            422,
            "",
        ),
        (
            "",
            "model/obj",
            format!("{tri}v 1 1 0\nf 1 2 3\nf 2 4 3\n").into_bytes(),
            422,
            "",
        ),
        ("?ior=-1", "model/obj", obj.clone().into_bytes(), 400, "ior"),
        (
            "?ior=abc",
            "model/obj",
            obj.clone().into_bytes(),
            400,
            "ior",
        ),
        (
            "?ior=1e999",
            "model/obj",
            obj.clone().into_bytes(),
            400,
            "ior",
        ),
        (
            "?ior=NaN",
            "model/obj",
            obj.clone().into_bytes(),
            400,
            "ior",
        ),
        (
            "?ior=1.5&ior=1.6",
            "model/obj",
            obj.clone().into_bytes(),
            400,
            "ior",
        ),
        (
            "?incident=0,0,0",
            "model/obj",
            obj.clone().into_bytes(),
            400,
            "incident",
        ),
        (
            "?incident=1,2",
            "model/obj",
            obj.clone().into_bytes(),
            400,
            "incident",
        ),
        (
            "?max_domains=0",
            "model/obj",
            obj.clone().into_bytes(),
            400,
            "max_domains",
        ),
        (
            "?max_domains=-3",
            "model/obj",
            obj.clone().into_bytes(),
            400,
            "max_domains",
        ),
        (
            "?tolerance=0",
            "model/obj",
            obj.clone().into_bytes(),
            400,
            "tolerance",
        ),
        (
            "?iorr=1.5",
            "model/obj",
            obj.clone().into_bytes(),
            400,
            "iorr",
        ),
    ];
    for (query, ct, body, status, needle) in cases {
        let r = server.fit(query, ct, body).await;
        if status == 200 {
            // An OBJ naming a material library fits without the library being read.
            assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
            continue;
        }
        let (code, message) = r.error();
        assert_eq!(r.status, status, "{query} {ct}: {code}: {message}");
        assert!(
            message.contains(needle),
            "{query} {ct}: {message:?} does not name {needle:?}"
        );
    }
    server.assert_healthy().await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_requests_are_413_before_the_work() {
    let mut config = test_config();
    config.limits.max_body_bytes = 64 << 10;
    config.limits.max_triangles = 100;
    let server = TestServer::start(config).await;
    // Declared length over the limit: refused from the header, before any of the body
    // is sent (a client still sending when the answer comes may see the connection
    // reset instead of reading it).
    let big = vec![b'#'; 200 << 10];
    let s = raw(
        server.addr,
        format!(
            "POST /v1/lenses HTTP/1.1\r\nhost: x\r\ncontent-type: model/obj\r\n\
             content-length: {}\r\nconnection: close\r\n\r\n",
            big.len()
        )
        .as_bytes(),
    )
    .await;
    let (status, body) = read_raw(&s).await;
    assert_eq!(status, 413, "{body}");
    assert!(body.contains("payload_too_large"), "{body}");
    // Chunked, no length given: refused once the stream passes the limit.
    let mut head = b"POST /v1/lenses HTTP/1.1\r\nhost: x\r\ncontent-type: model/obj\r\n\
         transfer-encoding: chunked\r\nconnection: close\r\n\r\n"
        .to_vec();
    for chunk in big.chunks(16 << 10) {
        head.extend_from_slice(format!("{:x}\r\n", chunk.len()).as_bytes());
        head.extend_from_slice(chunk);
        head.extend_from_slice(b"\r\n");
    }
    head.extend_from_slice(b"0\r\n\r\n");
    let s = raw(server.addr, &head).await;
    let (status, body) = read_raw(&s).await;
    assert_eq!(status, 413, "{body}");
    assert!(body.contains("payload_too_large"), "{body}");
    // More triangles than the limit: refused by the loader, naming the count.
    let r = server.fit("", "model/obj", lens_obj()).await;
    assert_eq!(r.status, 413);
    assert!(r.error().1.contains("triangles"), "{}", r.error().1);
    assert_eq!(server.health().await["status"], "ok");
    let small = write::write_obj(&lens_mesh(2, 8));
    let r = server.fit("", "model/obj", small).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    server.stop().await;
}

/// Opens a fit whose body never finishes: it holds its admission until the connection drops.
async fn stuck_fit(addr: SocketAddr) -> TcpStream {
    raw(
        addr,
        b"POST /v1/lenses HTTP/1.1\r\nhost: x\r\ncontent-type: model/obj\r\ncontent-length: 1000\r\n\r\nv 0 0 0\n",
    )
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_answers_503_at_once() {
    let mut config = test_config();
    config.limits.max_fits = 1;
    config.limits.fit_queue = 0;
    let server = TestServer::start(config).await;
    let stuck = stuck_fit(server.addr).await;
    wait_for_health(&server, |h| h["fits_in_flight"] == 1).await;
    let r = server.fit("", "model/obj", lens_obj()).await;
    assert_eq!(r.status, 503);
    assert_eq!(r.error().0, "unavailable");
    assert_eq!(r.header("retry-after"), Some("1"));
    // Shedding did not wait for the slot: the request holding it is still in flight
    // (its body never completes), so the 503 came before any slot was free.
    let h = server.health().await;
    assert_eq!(h["fits_in_flight"], 1, "shedding waited for the slot: {h}");
    drop(stuck);
    wait_for_health(&server, |h| h["fits_in_flight"] == 0).await;
    server.assert_healthy().await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_over_its_time_is_503_json() {
    let mut config = test_config();
    // The stuck request never sends its body, so it outlasts any limit; the limit is
    // long enough for the good fit after it, with the other tests' renders running.
    config.limits.request_timeout = Duration::from_secs(2);
    let server = TestServer::start(config).await;
    let stuck = stuck_fit(server.addr).await;
    let (status, body) = read_raw(&stuck).await;
    assert_eq!(status, 503, "{body}");
    let v: Value = serde_json::from_str(&body).expect("JSON");
    assert_eq!(v["error"]["code"], "unavailable");
    server.assert_healthy().await;
    server.stop().await;
}

/// A client that never finishes its body cannot hold the server past the shutdown grace.
/// The body and request timeouts are set far beyond `stop`'s 20 s liveness guard, so the
/// grace period is the only thing that can end the request in time: `serve` returning
/// and the held connection being closed are the events asserted. That shutdown waits
/// for the requests in flight and answers them is
/// `faults::sigterm_under_load_finishes_what_is_in_flight_and_exits_0`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_is_bounded_by_its_grace_period() {
    let mut config = test_config();
    config.shutdown_grace = Duration::from_millis(500);
    config.limits.body_timeout = Duration::from_secs(600);
    config.limits.request_timeout = Duration::from_secs(600);
    let server = TestServer::start(config).await;
    server.assert_healthy().await;
    let stuck = stuck_fit(server.addr).await;
    wait_for_health(&server, |h| h["fits_in_flight"] == 1).await;
    server.stop().await;
    // The held request was cut off, not answered: its connection ends (end of file or a
    // reset) without a byte of response. 20 s is a liveness guard.
    let closed = tokio::time::timeout(Duration::from_secs(20), async {
        let mut chunk = [0u8; 1024];
        loop {
            if stuck.readable().await.is_err() {
                return Ok(());
            }
            match stuck.try_read(&mut chunk) {
                Ok(0) => return Ok(()),
                Ok(n) => return Err(String::from_utf8_lossy(&chunk[..n]).into_owned()),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(_) => return Ok(()),
            }
        }
    })
    .await
    .expect("the held connection is closed once serve returns");
    assert_eq!(closed, Ok(()), "the held request was answered");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_binary_serves_and_stops_on_sigterm() {
    use std::io::BufRead;
    use std::process::{Command, Stdio};
    for args in [&["serve", "--addr", "127.0.0.1:0"][..], &[][..]] {
        let mut child = Command::new(common_bin())
            .args(args)
            .env("LENSFIT_ADDR", "127.0.0.1:0")
            .stderr(Stdio::piped())
            .spawn()
            .expect("lensfit starts");
        let stderr = child.stderr.take().expect("stderr");
        let mut lines = std::io::BufReader::new(stderr).lines();
        let first = lines.next().expect("a line").expect("text");
        let url = first
            .strip_prefix("lensfit listening on http://")
            .unwrap_or_else(|| panic!("unexpected first line {first:?}"));
        let addr: SocketAddr = url.parse().expect("an address");
        // Keep reading the log so the child never blocks on a full pipe.
        let log = std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>());
        let client: Client<HttpConnector, Full<Bytes>> =
            Client::builder(TokioExecutor::new()).build_http();
        let resp = client
            .get(format!("http://{addr}/healthz").parse().unwrap())
            .await
            .expect("healthz answers");
        assert_eq!(resp.status(), 200);
        drop(client);
        let status = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .expect("kill runs");
        assert!(status.success());
        // A liveness guard: the process must exit, and 10 s bounds a hang.
        let t = Instant::now();
        let code = loop {
            if let Some(code) = child.try_wait().expect("wait") {
                break code;
            }
            assert!(
                t.elapsed() < Duration::from_secs(10),
                "no exit after SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        assert!(code.success(), "exit status {code}");
        let log = log.join().expect("log reader");
        assert!(
            log.iter()
                .any(|l| l.contains("/healthz") && l.contains("status=200")),
            "one log line per request with its status: {log:?}"
        );
    }
}

fn common_bin() -> std::path::PathBuf {
    super::common::lensfit_bin()
}

fn demo_scene() -> Value {
    let path = super::common::fixture("demo-scene.json");
    serde_json::from_slice(&std::fs::read(path).expect("the demo scene")).expect("JSON")
}

/// A small scene: a lens over the grid, `width × height`, with `refraction`.
fn small_scene(width: u64, height: u64, refraction: &str) -> Value {
    let mut scene = demo_scene();
    scene["camera"]["width"] = width.into();
    scene["camera"]["height"] = height.into();
    scene["refraction"] = refraction.into();
    scene
}

async fn post_scene(api: &Api, scene: &Value) -> Reply {
    api.call(
        Method::POST,
        "/v1/render",
        Some("application/json"),
        serde_json::to_vec(scene).unwrap(),
    )
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn renders_exactly_what_the_library_renders() {
    use lensfit::render::scene::{RefuseFiles, Scene, SceneLimits};
    let server = TestServer::start(test_config()).await;
    for model in ["none", "paraxial-lens", "exact-lens"] {
        let scene = small_scene(64, 48, model);
        let r = post_scene(&server, &scene).await;
        assert_eq!(
            r.status,
            200,
            "{model}: {}",
            String::from_utf8_lossy(&r.body)
        );
        assert_eq!(r.header("content-type"), Some("image/png"));
        let img = image::load_from_memory(&r.body).expect("a PNG").to_rgb8();
        assert_eq!(img.dimensions(), (64, 48));
        // The service is a thin shell: the same bytes as the library's own render.
        let bytes = serde_json::to_vec(&scene).unwrap();
        let parsed = Scene::from_json(&bytes, &SceneLimits::default(), &RefuseFiles).unwrap();
        let frame = lensfit::render::render(&parsed, &Default::default()).unwrap();
        assert_eq!(r.body, frame.png().unwrap(), "{model}");
        assert_eq!(r.header("x-lensfit-auto"), None, "{model}");
    }
    server.stop().await;
}

/// Under `auto` the image is the library's, and the `x-lensfit-auto` header says what it
/// chose: the budget, the traced share, and per lens domain the model and its estimate.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auto_says_what_it_chose_in_a_header() {
    use lensfit::render::scene::{RefuseFiles, Scene, SceneLimits};
    let server = TestServer::start(test_config()).await;
    let mut scene = small_scene(64, 48, "auto");
    scene["max_error_deg"] = 0.5.into();
    let r = post_scene(&server, &scene).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let bytes = serde_json::to_vec(&scene).unwrap();
    let parsed = Scene::from_json(&bytes, &SceneLimits::default(), &RefuseFiles).unwrap();
    let frame = lensfit::render::render(&parsed, &Default::default()).unwrap();
    assert_eq!(r.body, frame.png().unwrap());
    let header: Value =
        serde_json::from_str(r.header("x-lensfit-auto").expect("the header")).expect("JSON");
    assert_eq!(header["budget_deg"], 0.5);
    assert_eq!(header["default_budget"], false);
    assert!(header["traced_share"].as_f64().is_some());
    let domains = header["domains"].as_array().unwrap();
    assert!(!domains.is_empty());
    for d in domains {
        let model = d["model"].as_str().unwrap();
        assert!(
            lensfit::render::scene::RefractionModel::from_name(model).is_ok(),
            "{model}"
        );
        assert_eq!(d["p95_deg"].is_null(), model == "ray-traced", "{d}");
    }
    assert_eq!(header["domains_omitted"], 0);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn trade_answers_the_report_and_refuses_over_the_limit() {
    use base64::Engine as _;
    let server = TestServer::start(test_config()).await;
    let post = |query: &'static str, scene: Value| {
        let api = server.api.clone();
        async move {
            api.call(
                Method::POST,
                &format!("/v1/trade{query}"),
                Some("application/json"),
                serde_json::to_vec(&scene).unwrap(),
            )
            .await
        }
    };
    // The spec check in `call` holds the whole report to the TradeReport schema.
    let r = post("?reference_spp=4", small_scene(32, 24, "paraxial-lens")).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.header("content-type"), Some("application/json"));
    let v = r.json();
    assert_eq!(v["runs"], 1);
    assert_eq!(v["reference"]["spp"], 4);
    assert_eq!(v["memory_measured"], false);
    // Two analytic shapes: every model and `auto`, three models through four maps, no
    // budgets.
    assert_eq!(v["configurations"].as_array().map(Vec::len), Some(19));
    for key in ["tradeoff_png", "sheet_png"] {
        let b64 = v[key].as_str().unwrap_or_else(|| panic!("no {key}"));
        let png = base64::engine::general_purpose::STANDARD
            .decode(b64)
            .expect("base64");
        assert!(png.starts_with(b"\x89PNG"), "{key}");
    }
    // Every render of the trade counts against one render's sample limit (512² × 16 in
    // the test config): 19 configurations of 512² pixels are over it.
    let r = post("", small_scene(512, 512, "paraxial-lens")).await;
    let (_, message) = r.error();
    assert_eq!(r.status, 413, "{message}");
    assert!(message.contains("samples of the trade"), "{message}");
    // At 1 spp its samples fit, but the 20 images it keeps (19 and the reference) hold
    // 20 × 256² pixels, more than one 512² render may have.
    let mut one_spp = small_scene(256, 256, "paraxial-lens");
    one_spp["spp"] = 1.into();
    let r = post("?reference_spp=1", one_spp).await;
    let (_, message) = r.error();
    assert_eq!(r.status, 413, "{message}");
    assert!(message.contains("pixels of the trade"), "{message}");
    for (query, needle) in [
        ("?runs=9", "runs"),
        ("?reference_spp=0", "reference_spp"),
        ("?spp=3", "spp"),
    ] {
        let r = post(query, small_scene(16, 16, "paraxial-lens")).await;
        let (_, message) = r.error();
        assert_eq!(r.status, 400, "{query}: {message}");
        assert!(message.contains(needle), "{query}: {message}");
    }
    server.assert_healthy().await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_scenes_are_4xx_naming_the_field() {
    let server = TestServer::start(test_config()).await;
    let mut with_path = small_scene(32, 32, "paraxial-lens");
    with_path["objects"][0]["shape"] = serde_json::json!({"mesh": {"path": "/etc/passwd"}});
    let mut with_face_path = small_scene(32, 32, "paraxial-lens");
    with_face_path["environment"] = serde_json::json!({"kind": "cube", "faces": {
        "px": "../../etc/passwd", "nx": "a", "py": "a", "ny": "a", "pz": "a", "nz": "a"}});
    let mut empty_mesh = small_scene(32, 32, "paraxial-lens");
    empty_mesh["objects"][0]["shape"] = serde_json::json!({"mesh": {"obj": "# nothing\n"}});
    let mut nan_mesh = small_scene(32, 32, "paraxial-lens");
    nan_mesh["objects"][0]["shape"] =
        serde_json::json!({"mesh": {"obj": "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"}});
    let cases: Vec<(Value, u16, &str)> = vec![
        (
            small_scene(100_000, 100_000, "paraxial-lens"),
            413,
            "pixels",
        ),
        (
            small_scene(1 << 33, 1, "paraxial-lens"),
            400,
            "camera.width",
        ),
        (small_scene(0, 10, "paraxial-lens"), 400, "camera.width"),
        (small_scene(32, 32, "wobbly"), 400, "refraction"),
        (with_path, 400, "objects[0].shape.mesh.path"),
        (with_face_path, 400, "environment.faces.px"),
        (empty_mesh, 422, "objects[0].shape.mesh.obj"),
        (nan_mesh, 400, "non-finite"),
        (serde_json::json!({"camera": 3}), 400, "Camera"),
        (serde_json::json!([]), 400, ""),
    ];
    for (scene, status, needle) in cases {
        let r = post_scene(&server, &scene).await;
        let (_, message) = r.error();
        assert_eq!(r.status, status, "{message}");
        assert!(
            message.contains(needle),
            "{message:?} does not name {needle:?}"
        );
    }
    let raw_cases: Vec<(Option<&str>, &[u8], u16)> = vec![
        (Some("application/json"), b"{\"camera\": ", 400),
        (Some("application/json"), b"\xff\xfe\x00garbage", 400),
        (
            Some("application/json"),
            b"{\"camera\": {\"width\": 1e999}}",
            400,
        ),
        (Some("text/plain"), b"{}", 415),
        (None, b"{}", 415),
    ];
    for (ct, body, status) in raw_cases {
        let r = server
            .call(Method::POST, "/v1/render", ct, body.to_vec())
            .await;
        assert_eq!(r.status, status, "{:?}", r.error());
    }
    server.assert_healthy().await;
    let r = post_scene(&server, &small_scene(16, 16, "paraxial-lens")).await;
    assert_eq!(r.status, 200);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_render_past_its_deadline_is_503_and_frees_its_slot() {
    let mut config = test_config();
    config.limits.render_timeout = Duration::from_millis(1);
    config.limits.max_renders = 1;
    let server = TestServer::start(config).await;
    let mut scene = small_scene(512, 512, "exact-lens");
    scene["spp"] = 16.into();
    let r = post_scene(&server, &scene).await;
    assert_eq!(r.status, 503, "{}", String::from_utf8_lossy(&r.body));
    // Stopped, not finished late: the server words this answer only from the renderer's
    // `Error::Interrupted`, which a frame that ran to its end never returns.
    assert!(r.error().1.contains("time limit"), "{:?}", r.error());
    wait_for_health(&server, |h| h["renders_in_flight"] == 0).await;
    server.assert_healthy().await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_render_queue_answers_503_at_once() {
    let mut config = test_config();
    config.limits.max_renders = 1;
    config.limits.render_queue = 0;
    let server = TestServer::start(config).await;
    let stuck = raw(
        server.addr,
        b"POST /v1/render HTTP/1.1\r\nhost: x\r\ncontent-type: application/json\r\ncontent-length: 1000\r\n\r\n{",
    )
    .await;
    wait_for_health(&server, |h| h["renders_in_flight"] == 1).await;
    let r = post_scene(&server, &small_scene(16, 16, "none")).await;
    assert_eq!(r.status, 503);
    assert_eq!(r.header("retry-after"), Some("1"));
    drop(stuck);
    wait_for_health(&server, |h| h["renders_in_flight"] == 0).await;
    let r = post_scene(&server, &small_scene(16, 16, "none")).await;
    assert_eq!(r.status, 200);
    server.stop().await;
}

#[test]
fn the_renderer_stops_at_its_deadline_or_cancel_flag() {
    use lensfit::render::scene::{RefuseFiles, Scene, SceneLimits};
    for model in ["paraxial-lens", "ray-traced"] {
        let bytes = serde_json::to_vec(&small_scene(32, 32, model)).unwrap();
        let scene = Scene::from_json(&bytes, &SceneLimits::default(), &RefuseFiles).unwrap();
        stops(&scene);
    }
}

fn stops(scene: &lensfit::render::scene::Scene) {
    use lensfit::render::{RenderOptions, render};
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    let past = RenderOptions {
        deadline: Some(Instant::now()),
        ..RenderOptions::default()
    };
    assert!(matches!(
        render(scene, &past),
        Err(lensfit::Error::Interrupted(_))
    ));
    let cancelled = RenderOptions {
        cancel: Some(Arc::new(AtomicBool::new(true))),
        ..RenderOptions::default()
    };
    assert!(matches!(
        render(scene, &cancelled),
        Err(lensfit::Error::Interrupted(_))
    ));
    let generous = RenderOptions {
        deadline: Some(Instant::now() + Duration::from_secs(600)),
        cancel: Some(Arc::new(AtomicBool::new(false))),
        ..RenderOptions::default()
    };
    let with = render(scene, &generous).unwrap();
    let without = render(scene, &RenderOptions::default()).unwrap();
    assert_eq!(with, without, "an unexpired deadline changes nothing");
}

#[test]
fn the_renderer_stops_mid_frame_when_cancelled() {
    use lensfit::render::scene::{RefuseFiles, Scene, SceneLimits};
    use lensfit::render::{RenderOptions, render};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    // 512 rows: many more bands (raster) and tiles (ray tracer) than threads, so work is
    // still to start when the first piece reports done and the flag goes up.
    for model in ["paraxial-lens", "ray-traced"] {
        let bytes = serde_json::to_vec(&small_scene(64, 512, model)).unwrap();
        let scene = Scene::from_json(&bytes, &SceneLimits::default(), &RefuseFiles).unwrap();
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = cancel.clone();
        let options = RenderOptions {
            cancel: Some(cancel),
            progress: Some(Arc::new(move |_, _| flag.store(true, Ordering::Relaxed))),
            ..RenderOptions::default()
        };
        let result = render(&scene, &options);
        assert!(
            matches!(result, Err(lensfit::Error::Interrupted(_))),
            "{model}: a frame cancelled midway must not come back as a finished one"
        );
    }
}

/// The field names serde lists in "unknown field `x`, expected one of `a`, `b`": the
/// fields the server reads at that spot.
fn expected_names(message: &str) -> Vec<String> {
    let Some((_, rest)) = message.split_once("expected") else {
        return Vec::new();
    };
    let rest = rest.split(" at line ").next().unwrap_or(rest);
    let mut names: Vec<String> = rest
        .split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_string)
        .collect();
    names.sort();
    names
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_scene_schema_lists_exactly_the_fields_the_server_reads() {
    use serde_json::json;
    let server = TestServer::start(test_config()).await;
    let spec = Spec::get();
    let base = small_scene(8, 8, "none");
    let faces = json!({"px": "a", "nx": "a", "py": "a", "ny": "a", "pz": "a", "nz": "a"});
    // (where in the spec, the scene with an unknown field `zz_probe` at that spot)
    let mut probes: Vec<(&str, Value)> = Vec::new();
    let mut at = |pointer: &'static str, f: &dyn Fn(&mut Value)| {
        let mut s = base.clone();
        f(&mut s);
        probes.push((pointer, s));
    };
    at("/components/schemas/Scene", &|s| s["zz_probe"] = 1.into());
    at("/components/schemas/Scene/properties/camera", &|s| {
        s["camera"]["zz_probe"] = 1.into()
    });
    at("/components/schemas/Scene/properties/lights/items", &|s| {
        s["lights"] = json!([{"direction": [0, 1, 0], "zz_probe": 1}])
    });
    at("/components/schemas/Environment/oneOf/0", &|s| {
        s["environment"] = json!({"kind": "grid", "zz_probe": 1})
    });
    at("/components/schemas/Environment/oneOf/1", &|s| {
        s["environment"] = json!({"kind": "cube", "faces": faces.clone(), "zz_probe": 1})
    });
    at(
        "/components/schemas/Environment/oneOf/1/properties/faces",
        &|s| {
            let mut f = faces.clone();
            f["zz_probe"] = 1.into();
            s["environment"] = json!({"kind": "cube", "faces": f})
        },
    );
    at("/components/schemas/Environment/oneOf/2", &|s| {
        s["environment"] = json!({"kind": "equirect", "image": "a", "zz_probe": 1})
    });
    at("/components/schemas/Environment/oneOf/3", &|s| {
        s["environment"] = json!({"kind": "scene", "zz_probe": 1})
    });
    at("/components/schemas/Object", &|s| {
        s["objects"][0]["zz_probe"] = 1.into()
    });
    at(
        "/components/schemas/Object/properties/shape/oneOf/0/properties/sphere",
        &|s| {
            s["objects"][0]["shape"] =
                json!({"sphere": {"center": [0, 0, 0], "radius": 1, "zz_probe": 1}})
        },
    );
    at(
        "/components/schemas/Object/properties/shape/oneOf/1/properties/lens",
        &|s| s["objects"][0]["shape"]["lens"]["zz_probe"] = 1.into(),
    );
    at(
        "/components/schemas/Object/properties/shape/oneOf/2/properties/mesh",
        &|s| s["objects"][0]["shape"] = json!({"mesh": {"obj": "", "zz_probe": 1}}),
    );
    at(
        "/components/schemas/Object/properties/material/oneOf/0/properties/glass",
        &|s| s["objects"][0]["material"]["glass"]["zz_probe"] = 1.into(),
    );
    at(
        "/components/schemas/Object/properties/material/oneOf/0/properties/glass/properties/kay_greenberg",
        &|s| s["objects"][0]["material"]["glass"]["kay_greenberg"] = json!({"zz_probe": 1}),
    );
    at(
        "/components/schemas/Object/properties/material/oneOf/1/properties/opaque",
        &|s| s["objects"][0]["material"] = json!({"opaque": {"color": [1, 1, 1], "zz_probe": 1}}),
    );
    for (pointer, scene) in probes {
        let r = post_scene(&server, &scene).await;
        assert_eq!(r.status, 400, "{pointer}");
        let read = expected_names(&r.error().1);
        let schema = spec
            .doc()
            .pointer(pointer)
            .unwrap_or_else(|| panic!("{pointer} not in spec"));
        let mut documented: Vec<String> = schema["properties"]
            .as_object()
            .unwrap_or_else(|| panic!("{pointer} has no properties"))
            .keys()
            .filter(|k| *k != "kind")
            .cloned()
            .collect();
        documented.sort();
        assert_eq!(
            read, documented,
            "{pointer}: the server reads {read:?}, the spec lists {documented:?}"
        );
    }
    // The tags of the tagged unions, and the refraction models.
    let variants = |pointer: &str, key: Option<&str>| -> Vec<String> {
        let mut v: Vec<String> = spec.doc().pointer(pointer).unwrap()["oneOf"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| match key {
                Some(k) => o["properties"][k]["const"].as_str().unwrap().to_string(),
                None => o["required"][0].as_str().unwrap().to_string(),
            })
            .collect();
        v.sort();
        v
    };
    let mut s = base.clone();
    s["environment"] = json!({"kind": "zz_probe"});
    let r = post_scene(&server, &s).await;
    assert_eq!(
        expected_names(&r.error().1),
        variants("/components/schemas/Environment", Some("kind"))
    );
    let mut s = base.clone();
    s["objects"][0]["shape"] = json!({"zz_probe": {}});
    let r = post_scene(&server, &s).await;
    assert_eq!(
        expected_names(&r.error().1),
        variants("/components/schemas/Object/properties/shape", None)
    );
    let mut s = base.clone();
    s["objects"][0]["material"] = json!({"zz_probe": {}});
    let r = post_scene(&server, &s).await;
    assert_eq!(
        expected_names(&r.error().1),
        variants("/components/schemas/Object/properties/material", None)
    );
    let r = post_scene(&server, &small_scene(8, 8, "zz_probe")).await;
    let message = r.error().1;
    let known = message.split("known models: ").nth(1).unwrap_or_default();
    let mut read: Vec<&str> = known.split(", ").collect();
    read.sort();
    let mut documented: Vec<&str> = spec
        .doc()
        .pointer("/components/schemas/Scene/properties/refraction/enum")
        .unwrap()
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    documented.sort();
    assert_eq!(read, documented, "{message}");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_readme_curl_lines_work_as_pasted() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("README.md")).expect("README.md");
    let lines: Vec<&str> = readme.lines().filter(|l| l.starts_with("curl ")).collect();
    assert_eq!(lines.len(), 4, "{lines:?}");
    let server = TestServer::start(test_config()).await;
    let between = |line: &str, start: &str, end: char| -> String {
        let from = line.find(start).map(|i| i + start.len()).expect(start);
        line[from..]
            .split(end)
            .next()
            .unwrap_or_default()
            .to_string()
    };
    for (line, status) in lines.iter().zip([200, 200, 400, 200]) {
        let content_type = between(line, "Content-Type: ", '\'');
        let file = between(line, "--data-binary @", ' ');
        let path = between(line, "http://127.0.0.1:8080", '\'');
        let body = std::fs::read(root.join(&file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        let r = server
            .call(Method::POST, &path, Some(&content_type), body)
            .await;
        assert_eq!(
            r.status,
            status,
            "{line}: {}",
            String::from_utf8_lossy(&r.body)
        );
        if status == 400 {
            let quoted = between(&readme, "`{\"error\"", '`');
            assert_eq!(
                format!("{{\"error\"{quoted}"),
                String::from_utf8_lossy(&r.body)
            );
        }
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_budget_splits_the_mesh_into_lens_domains() {
    use lensfit::math::{Mat3, Vec3};
    let server = TestServer::start(test_config()).await;
    // Two separate lenses side by side: a domain cannot span both.
    let a = lens_mesh(8, 16);
    let other = LensSpec {
        rho1: 0.3,
        rho2: -0.6,
        thickness: 0.5,
        aperture: 1.0,
    };
    let b = r#gen::lens(&other, 8, 16)
        .unwrap()
        .transformed(&Mat3::identity(), &Vec3::new(5.0, 0.0, 0.0), 1.0)
        .unwrap();
    let obj = write::write_obj(&lensfit::mesh::Mesh::merge(&[a, b]).unwrap());
    let r = server.fit("?max_domains=2", "model/obj", obj.clone()).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let fit = r.json();
    let domains = fit["domains"].as_array().unwrap();
    assert_eq!(domains.len(), 2, "{fit}");
    let mut found: Vec<(f64, f64)> = domains
        .iter()
        .map(|d| {
            let l = &d["lens"];
            (l["rho1"].as_f64().unwrap(), l["rho2"].as_f64().unwrap())
        })
        .collect();
    found.sort_by(|x, y| x.0.total_cmp(&y.0));
    // Each part is its own domain, its lens within 1e-4 of the truth: on this coarse
    // (8 × 16) tessellation the domain's fit may leave out faces it does not explain,
    // for a lower optical error, where the single-lens fit recovers it to rounding.
    for ((r1, r2), spec) in found.iter().zip([other, LENS]) {
        assert!(
            (r1 - spec.rho1).abs() < 1e-4 && (r2 - spec.rho2).abs() < 1e-4,
            "{found:?}"
        );
    }
    let total: u64 = domains
        .iter()
        .map(|d| d["triangles"].as_u64().unwrap())
        .sum();
    assert_eq!(total, fit["mesh"]["triangles"].as_u64().unwrap());
    // Fewer domains than separate parts is a bad parameter, named.
    let r = server.fit("?max_domains=1", "model/obj", obj.clone()).await;
    assert_eq!(r.status, 400);
    assert!(r.error().1.contains("max_domains"), "{:?}", r.error());
    let r = server.fit("?max_domains=1025", "model/obj", obj).await;
    assert_eq!(r.status, 400);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lenses_answer_a_glb_and_a_preview_on_request() {
    let mut config = test_config();
    config.limits.max_pixels = 1 << 20;
    let server = TestServer::start(config).await;
    let mesh = lens_mesh(8, 16);
    let obj = write::write_obj(&mesh);
    // An OBJ becomes clear glass with the fitted thickness: what the library writes.
    let r = server
        .fit("?output=gltf&ior=1.6", "model/obj", obj.clone())
        .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.header("content-type"), Some("model/gltf-binary"));
    let request = lensfit::api::request::FitRequest {
        ior: Some(1.6),
        ..Default::default()
    };
    let loaded = lensfit::mesh::load_bytes(obj.as_bytes(), lensfit::mesh::Format::Obj).unwrap();
    let expected = lensfit::api::gltf::write_mesh_lenses(
        &loaded,
        &request,
        lensfit::api::gltf::Container::Glb,
        &lensfit::interrupt::Interrupt::default(),
    )
    .unwrap();
    assert_eq!(&r.body[..], &expected.bytes[..]);
    // A GLB is written back: its thickness read again by the glTF reader.
    let glass = r.body.clone();
    let r = server
        .fit("?output=gltf", "model/gltf-binary", glass.clone())
        .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let (doc, _) = gltf::Gltf::from_slice(&r.body)
        .map(|g| (g.document, ()))
        .unwrap();
    let material = doc.materials().next().unwrap();
    let thickness = material.volume().unwrap().thickness_factor();
    assert!(
        (f64::from(thickness) - LENS.thickness).abs() < 1e-3,
        "{thickness}"
    );
    // A GLB without a transmissive material has no thickness to carry: 422, named.
    let r = server
        .fit("?output=gltf", "model/gltf-binary", write::write_glb(&mesh))
        .await;
    assert_eq!(r.status, 422);
    assert!(r.error().1.contains("transmissive"), "{:?}", r.error());
    // The preview: a PNG of the size asked, the CLI's by default.
    let r = server
        .fit(
            "?output=preview&width=120&height=90",
            "model/obj",
            obj.clone(),
        )
        .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.header("content-type"), Some("image/png"));
    let png = image::load_from_memory(&r.body).unwrap();
    assert_eq!((png.width(), png.height()), (120, 90));
    let r = server
        .fit("?output=preview", "model/obj", obj.clone())
        .await;
    let png = image::load_from_memory(&r.body).unwrap();
    assert_eq!((png.width(), png.height()), (768, 576));
    // Outputs are told apart by the cache.
    let r = server.fit("", "model/obj", obj.clone()).await;
    assert_eq!(r.header("content-type"), Some("application/json"));
    assert_lens(&r.json());
    // Bad outputs and sizes are 400s naming the parameter; a preview over the
    // server's pixel limit is a 413.
    for (query, named) in [
        ("?output=svg", "output"),
        ("?width=10", "output=preview"),
        ("?output=gltf&height=10", "output=preview"),
        ("?output=preview&width=0", "width"),
        ("?output=preview&height=9000", "height"),
    ] {
        let r = server.fit(query, "model/obj", obj.clone()).await;
        assert_eq!(r.status, 400, "{query}");
        assert!(r.error().1.contains(named), "{query}: {:?}", r.error());
    }
    let r = server
        .fit("?output=preview&width=8192&height=8192", "model/obj", obj)
        .await;
    assert_eq!(r.status, 413, "{}", String::from_utf8_lossy(&r.body));
    server.assert_healthy().await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_is_served_whole_from_the_binary() {
    let server = TestServer::start(test_config()).await;
    let page = server.call(Method::GET, "/", None, Bytes::new()).await;
    assert_eq!(page.status, 200);
    assert_eq!(
        page.header("content-type"),
        Some("text/html; charset=utf-8")
    );
    let html = String::from_utf8(page.body.to_vec()).unwrap();
    for (path, kind) in [("/page.js", "text/javascript"), ("/page.css", "text/css")] {
        assert!(html.contains(path), "the page does not load {path}");
        let r = server.call(Method::GET, path, None, Bytes::new()).await;
        assert_eq!(r.status, 200, "{path}");
        assert!(
            r.header("content-type").unwrap().starts_with(kind),
            "{path}"
        );
        // Nothing from elsewhere: no CDN, no absolute URL to load.
        let text = String::from_utf8(r.body.to_vec()).unwrap();
        for file in [&html, &text] {
            assert!(
                !file.contains("http://") && !file.contains("https://"),
                "{path}"
            );
        }
    }
    server.stop().await;
}
