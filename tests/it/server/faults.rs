//! Hostile requests against a running server: each gets a typed answer (or its
//! connection is closed), stops using the server's slots soon, and leaves the fit and
//! render routes answering.

use std::time::{Duration, Instant};

use serde_json::Value;

use super::{
    Api, TestServer, lens_obj, post_scene, raw, read_raw, small_scene, test_config, wait_for_health,
};

/// The fit and the render routes both still answer 200.
async fn both_routes_answer(api: &Api) {
    api.assert_healthy().await;
    let r = post_scene(api, &small_scene(32, 24, "paraxial-lens")).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
}

/// A binary PLY whose header declares an element of 2⁶² items and no properties
/// before a real triangle.
fn ply_with_a_huge_empty_element() -> Vec<u8> {
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement junk 4611686018427387904\n\
        element vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
        element face 1\nproperty list uchar int vertex_indices\nend_header\n"
        .to_vec();
    for v in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.push(3);
    for i in [0i32, 1, 2] {
        b.extend_from_slice(&i.to_le_bytes());
    }
    b
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ply_declaring_a_huge_empty_element_gets_the_fits_own_422() {
    let server = TestServer::start(test_config()).await;
    let r = server
        .fit("", "model/ply", ply_with_a_huge_empty_element())
        .await;
    // One flat triangle is read and cannot be fitted: the fit's own 422. A reader that
    // walked the 2⁶² empty items would have been answered 503 at the request timeout.
    assert_eq!(r.status, 422, "{}", String::from_utf8_lossy(&r.body));
    both_routes_answer(&server).await;
    server.stop().await;
}

/// A noisy sphere: thousands of triangles no small number of lenses explains, so a
/// lens-domain search under a tight budget runs for a long time.
fn noisy_sphere_obj() -> String {
    let m = lensfit::mesh::r#gen::sphere(1.0, 60, 120).unwrap();
    let mut s = String::new();
    for (i, p) in m.positions().iter().enumerate() {
        let k = (i as f64 * 0.618_033_988_749_895).fract() - 0.5;
        let q = p * (1.0 + 0.02 * k);
        s += &format!("v {} {} {}\n", q.x, q.y, q.z);
    }
    for t in m.triangles() {
        s += &format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fit_past_its_time_stops_and_frees_its_slot() {
    let mut config = test_config();
    config.limits.max_fits = 1;
    // Far below what reading, checking and fitting the 28k-triangle mesh take (about
    // 0.2 s on the 2-core build machine; the domain search itself now stops early, at
    // the mesh's resolution, so a long search cannot be counted on to outlast it).
    config.limits.request_timeout = Duration::from_millis(30);
    let server = TestServer::start(config).await;
    let r = server
        .fit(
            "?tolerance=0.000001&max_domains=1024",
            "model/obj",
            noisy_sphere_obj(),
        )
        .await;
    assert_eq!(r.status, 503, "{}", String::from_utf8_lossy(&r.body));
    // The worker stops at the deadline and gives its one slot back: the next fit runs
    // (before, the search went on for as long as it took, holding the slot).
    wait_for_health(&server, |h| h["fits_in_flight"] == 0).await;
    let r = server.fit("", "model/obj", lens_obj()).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_hangs_up_mid_fit_frees_its_slot() {
    let mut config = test_config();
    config.limits.max_fits = 1;
    let server = TestServer::start(config).await;
    let body = noisy_sphere_obj();
    let head = format!(
        "POST /v1/lenses?tolerance=0.000001&max_domains=1024 HTTP/1.1\r\nhost: x\r\n\
         content-type: model/obj\r\ncontent-length: {}\r\n\r\n",
        body.len()
    );
    let conn = raw(server.addr, &[head.as_bytes(), body.as_bytes()].concat()).await;
    wait_for_health(&server, |h| h["fits_in_flight"] == 1).await;
    drop(conn);
    wait_for_health(&server, |h| h["fits_in_flight"] == 0).await;
    both_routes_answer(&server).await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_hangs_up_mid_upload_or_mid_render_frees_its_slot() {
    let mut config = test_config();
    config.limits.max_renders = 1;
    let server = TestServer::start(config).await;
    // Mid-upload: half a body, then gone.
    let conn = raw(
        server.addr,
        b"POST /v1/lenses HTTP/1.1\r\nhost: x\r\ncontent-type: model/obj\r\n\
          content-length: 100000\r\n\r\nv 0 0 0\nv 1 0 0\n",
    )
    .await;
    wait_for_health(&server, |h| h["fits_in_flight"] == 1).await;
    drop(conn);
    wait_for_health(&server, |h| h["fits_in_flight"] == 0).await;
    // Mid-render: a long frame, then gone.
    let mut scene = small_scene(512, 512, "ray-traced");
    scene["spp"] = 16.into();
    let body = serde_json::to_vec(&scene).unwrap();
    let head = format!(
        "POST /v1/render HTTP/1.1\r\nhost: x\r\ncontent-type: application/json\r\n\
         content-length: {}\r\n\r\n",
        body.len()
    );
    let conn = raw(server.addr, &[head.as_bytes(), &body].concat()).await;
    wait_for_health(&server, |h| h["renders_in_flight"] == 1).await;
    drop(conn);
    wait_for_health(&server, |h| h["renders_in_flight"] == 0).await;
    both_routes_answer(&server).await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_headers_and_bodies_are_cut_off() {
    let mut config = test_config();
    config.limits.header_timeout = Duration::from_millis(300);
    config.limits.body_timeout = Duration::from_millis(300);
    let server = TestServer::start(config).await;
    // Headers that never end: the connection is closed (hyper says nothing).
    let mut slow = Vec::new();
    for _ in 0..20 {
        slow.push(raw(server.addr, b"POST /v1/lenses HTTP/1.1\r\nhost: x\r\n").await);
    }
    // A body that never ends: 408 in the JSON shape.
    let body = raw(
        server.addr,
        b"POST /v1/lenses HTTP/1.1\r\nhost: x\r\ncontent-type: model/obj\r\n\
          content-length: 1000\r\n\r\nv 0 0 0\n",
    )
    .await;
    let (status, text) = read_raw(&body).await;
    assert_eq!(status, 408, "{text}");
    let v: Value = serde_json::from_str(&text).expect("JSON");
    assert_eq!(v["error"]["code"], "request_timeout");
    for s in &slow {
        let (status, text) = read_raw(s).await;
        assert_eq!((status, text.as_str()), (0, ""), "the connection is closed");
    }
    both_routes_answer(&server).await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_beyond_the_cap_wait_and_health_still_answers() {
    let mut config = test_config();
    config.limits.max_connections = 8;
    config.limits.header_timeout = Duration::from_millis(500);
    let server = TestServer::start(config).await;
    let mut idle = Vec::new();
    for _ in 0..32 {
        idle.push(raw(server.addr, b"GET /hea").await);
    }
    // The capped connections are closed at the header timeout, and the rest served.
    let h = server.health().await;
    assert_eq!(h["status"], "ok");
    both_routes_answer(&server).await;
    drop(idle);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hypers_own_errors_have_the_json_body() {
    let server = TestServer::start(test_config()).await;
    let cases: [(Vec<u8>, u16); 3] = [
        (b"GET / HTTP/1.1\r\nho st: x\r\n\r\n".to_vec(), 400),
        (
            format!("GET /{} HTTP/1.1\r\nhost: x\r\n\r\n", "a".repeat(70_000)).into_bytes(),
            414,
        ),
        (
            format!(
                "GET / HTTP/1.1\r\nhost: x\r\nx-big: {}\r\n\r\n",
                "b".repeat(500_000)
            )
            .into_bytes(),
            431,
        ),
    ];
    for (request, want) in cases {
        let conn = raw(server.addr, &request).await;
        let (status, text) = read_raw(&conn).await;
        assert_eq!(status, want, "{text}");
        let v: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text:?}"));
        assert!(v["error"]["message"].is_string(), "{v}");
    }
    both_routes_answer(&server).await;
    server.stop().await;
}

/// A scene with `objects` and `environment` in place of the small scene's.
fn scene_with(objects: Value, environment: Value) -> Value {
    let mut scene = small_scene(32, 24, "paraxial-lens");
    scene["objects"] = objects;
    scene["environment"] = environment;
    scene
}

/// A grey PNG of `w × h`, base64.
fn png_base64(w: u32, h: u32) -> String {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(
            &vec![128u8; (w * h) as usize],
            w,
            h,
            image::ExtendedColorType::L8,
        )
        .unwrap();
    base64::Engine::encode(&base64::engine::general_purpose::STANDARD, out)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tiny_scenes_that_would_take_gigabytes_are_413() {
    let server = TestServer::start(test_config()).await;
    let glass = serde_json::json!({"glass": {"ior": 1.5}});
    let narrow_lens = serde_json::json!([{"shape": {"lens": {"rho1": 0, "rho2": 0,
        "thickness": 1000, "aperture": 0.01, "center": [0, 0, 0], "axis": [0, 0, 1]}},
        "material": glass}]);
    let face = png_base64(2048, 2048);
    let faces = serde_json::json!({"kind": "cube", "faces": {"px": face, "nx": face,
        "py": face, "ny": face, "pz": face, "nz": face}});
    let sphere = serde_json::json!({"shape": {"sphere": {"center": [0, 0, 0], "radius": 0.1}},
        "material": glass});
    let many_glass = Value::Array(vec![sphere.clone(); 256]);
    let cases = [
        (
            "lens tessellation",
            scene_with(narrow_lens, serde_json::json!({"kind": "grid"})),
            "triangles",
        ),
        (
            "big cube faces",
            scene_with(Value::Array(vec![sphere.clone()]), faces),
            "cube face",
        ),
        (
            "tall equirect",
            scene_with(
                Value::Array(vec![sphere.clone()]),
                serde_json::json!({"kind": "equirect", "image": png_base64(1, 8192)}),
            ),
            "equirect image height",
        ),
        (
            "a scene map per glass object",
            scene_with(
                many_glass,
                serde_json::json!({"kind": "scene", "resolution": 1024}),
            ),
            "environment texels",
        ),
    ];
    let limits = lensfit::server::handlers::scene_limits(&test_config().limits);
    for (what, scene, phrase) in cases {
        let r = post_scene(&server, &scene).await;
        assert_eq!(
            r.status,
            413,
            "{what}: {}",
            String::from_utf8_lossy(&r.body)
        );
        assert!(r.error().1.contains(phrase), "{what}: {:?}", r.error());
        // Refused before anything is built: reading the scene under the server's limits
        // already fails with the same count, so no tessellation, map or frame is made.
        let bytes = serde_json::to_vec(&scene).unwrap();
        let err = lensfit::render::scene::Scene::from_json(
            &bytes,
            &limits,
            &lensfit::render::scene::RefuseFiles,
        )
        .err()
        .unwrap_or_else(|| panic!("{what}: the scene was read"));
        assert!(err.to_string().contains(phrase), "{what}: {err}");
    }
    both_routes_answer(&server).await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn extreme_numbers_get_typed_answers_not_internal_messages() {
    let server = TestServer::start(test_config()).await;
    let far = serde_json::json!([{"shape": {"lens": {"rho1": 0.5, "rho2": -0.5,
        "thickness": 0.6, "aperture": 1, "center": [1e308, 0, 0], "axis": [0, 0, 1]}}}]);
    let r = post_scene(
        &server,
        &scene_with(far, serde_json::json!({"kind": "grid"})),
    )
    .await;
    assert_eq!(r.status, 400, "{}", String::from_utf8_lossy(&r.body));
    assert!(
        r.error().1.contains("objects[0].shape.lens.center"),
        "{:?}",
        r.error()
    );
    let thin = serde_json::json!([{"shape": {"sphere": {"center": [0, 0, 0], "radius": 1}},
        "material": {"glass": {"ior": 1e-300}}}]);
    let r = post_scene(
        &server,
        &scene_with(thin, serde_json::json!({"kind": "grid"})),
    )
    .await;
    assert_eq!(r.status, 400, "{}", String::from_utf8_lossy(&r.body));
    assert!(
        r.error().1.contains("objects[0].material.glass.ior"),
        "{:?}",
        r.error()
    );
    for query in ["?tolerance=1e400", "?tolerance=inf", "?ior=1e400"] {
        let r = server.fit(query, "model/obj", lens_obj()).await;
        assert_eq!(
            r.status,
            400,
            "{query}: {}",
            String::from_utf8_lossy(&r.body)
        );
    }
    let r = server.fit("?ior=1e200", "model/obj", lens_obj()).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let lens = &r.json()["domains"][0]["lens"];
    assert!(lens["paraxial"]["gamma"].is_f64(), "{lens}");
    both_routes_answer(&server).await;
    server.stop().await;
}

/// A fit that holds its running slot for seconds (about 3 s of CPU in a release
/// build), or until its client hangs up: a lens-domain search of a noisy sphere under
/// a budget no domain meets.
async fn long_fit(addr: std::net::SocketAddr) -> tokio::net::TcpStream {
    let body = noisy_sphere_obj();
    let head = format!(
        "POST /v1/lenses?tolerance=0.000001&max_domains=1024 HTTP/1.1\r\nhost: x\r\n\
         content-type: model/obj\r\ncontent-length: {}\r\n\r\n",
        body.len()
    );
    raw(addr, &[head.as_bytes(), body.as_bytes()].concat()).await
}

/// Eight identical fits in flight at once are computed once. A long fit holds the one
/// running slot, so all eight are admitted and seven of them wait on the computation
/// of the eighth, which waits for the slot; the cache keeps nothing (0 bytes), so an
/// answer computed twice would count two misses.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_identical_fits_share_one_computation() {
    let mut config = test_config();
    config.limits.max_fits = 1;
    config.cache_bytes = 0;
    let server = TestServer::start(config).await;
    let blocker = long_fit(server.addr).await;
    wait_for_health(&server, |h| h["fits_running"] == 1).await;
    let body = lensfit::mesh::write::write_obj(&super::lens_mesh(12, 24));
    let tasks: Vec<_> = (0..8)
        .map(|_| {
            let (api, body) = (server.api.clone(), body.clone());
            tokio::spawn(async move { api.fit("?ior=1.5", "model/obj", body).await })
        })
        .collect();
    wait_for_health(&server, |h| {
        h["fits_in_flight"] == 9 && h["cache"]["waiting"] == 7 && h["fits_running"] == 1
    })
    .await;
    assert_eq!(server.health().await["cache"]["misses"], 0);
    // The slot is freed: the one computation runs and answers all eight.
    drop(blocker);
    let mut replies = Vec::new();
    for t in tasks {
        replies.push(t.await.expect("a fit task"));
    }
    assert!(replies.iter().all(|r| r.status == 200));
    assert!(replies.iter().all(|r| r.body == replies[0].body));
    let misses = replies
        .iter()
        .filter(|r| r.header("x-lensfit-cache") == Some("miss"))
        .count();
    assert_eq!(misses, 1);
    let h = server.health().await;
    assert_eq!(
        (
            &h["cache"]["misses"],
            &h["cache"]["hits"],
            &h["cache"]["waiting"]
        ),
        (&Value::from(1), &Value::from(7), &Value::from(0)),
        "{h}"
    );
    assert_eq!(h["cache"]["entries"], 0, "{h}");
    super::assert_lens(&replies[0].json());
    both_routes_answer(&server).await;
    server.stop().await;
}

/// A raw HTTP/1.1 request split in two: everything but the last `held` bytes of the
/// body, then the rest.
fn split_request(path: &str, content_type: &str, body: &[u8], held: usize) -> (Vec<u8>, Vec<u8>) {
    let mut first = format!(
        "POST {path} HTTP/1.1\r\nhost: x\r\nconnection: close\r\ncontent-type: {content_type}\r\n\
         content-length: {}\r\n\r\n",
        body.len()
    )
    .into_bytes();
    let cut = body.len().saturating_sub(held);
    first.extend_from_slice(&body[..cut]);
    (first, body[cut..].to_vec())
}

/// `(status, headers, body)` of the whole response on a blocking connection.
fn read_response(s: &mut std::net::TcpStream) -> (u16, String, Vec<u8>) {
    use std::io::Read;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).expect("the response");
    let split = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| panic!("no response head in {:?}", String::from_utf8_lossy(&buf)));
    let head = String::from_utf8_lossy(&buf[..split]).into_owned();
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    (status, head, buf[split + 4..].to_vec())
}

/// SIGTERM to the real binary under load: the fits and the render in flight (their
/// bodies half sent when the signal arrives) are answered in full, new connections are
/// refused from then on, and the process exits 0.
#[test]
fn sigterm_under_load_finishes_what_is_in_flight_and_exits_0() {
    use std::io::{BufRead, Write};
    use std::net::{SocketAddr, TcpStream};
    use std::process::{Command, Stdio};

    let mut child = Command::new(crate::common::lensfit_bin())
        .args(["serve", "--addr", "127.0.0.1:0", "--threads", "2"])
        .args([
            "--max-fits",
            "2",
            "--max-renders",
            "1",
            "--render-threads",
            "1",
        ])
        .stderr(Stdio::piped())
        .spawn()
        .expect("lensfit starts");
    let stderr = child.stderr.take().expect("stderr");
    let mut lines = std::io::BufReader::new(stderr).lines();
    let first = lines.next().expect("a line").expect("text");
    let addr: SocketAddr = first
        .strip_prefix("lensfit listening on http://")
        .unwrap_or_else(|| panic!("unexpected first line {first:?}"))
        .parse()
        .expect("an address");
    let log = std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>());
    let health = || -> Value {
        let mut s = TcpStream::connect(addr).expect("connect");
        s.write_all(b"GET /healthz HTTP/1.1\r\nhost: x\r\nconnection: close\r\n\r\n")
            .expect("write");
        let (status, _, body) = read_response(&mut s);
        assert_eq!(status, 200);
        serde_json::from_slice(&body).expect("health JSON")
    };

    let fit_body = super::lens_obj().into_bytes();
    let scene = serde_json::to_vec(&super::small_scene(32, 24, "paraxial-lens")).unwrap();
    let requests = [
        split_request("/v1/lenses", "model/obj", &fit_body, 100),
        split_request("/v1/lenses?ior=1.6", "model/obj", &fit_body, 100),
        split_request("/v1/render", "application/json", &scene, 10),
    ];
    let mut open = Vec::new();
    for (head, rest) in &requests {
        let mut s = TcpStream::connect(addr).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        s.write_all(head).expect("the first part");
        open.push((s, rest));
    }
    // Each 10 s deadline below is a liveness guard against a state that never comes, not
    // a claim about how soon it comes.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let h = health();
        if h["fits_in_flight"] == 2 && h["renders_in_flight"] == 1 {
            break;
        }
        assert!(Instant::now() < deadline, "the requests never arrived: {h}");
        std::thread::sleep(Duration::from_millis(10));
    }

    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success());
    // New connections are refused once the server has stopped listening, while the
    // requests above are still held open (their bodies are not complete).
    let deadline = Instant::now() + Duration::from_secs(10);
    while TcpStream::connect(addr).is_ok() {
        assert!(
            Instant::now() < deadline,
            "still accepting connections after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        child.try_wait().expect("wait").is_none(),
        "exited with requests in flight"
    );

    let mut answers = Vec::new();
    for (mut s, rest) in open {
        s.write_all(rest).expect("the rest of the body");
        answers.push(read_response(&mut s));
    }
    for (status, head, body) in &answers[..2] {
        assert_eq!(*status, 200, "{head}\n{}", String::from_utf8_lossy(body));
        let fit: Value = serde_json::from_slice(body).expect("fit JSON");
        assert_eq!(fit["domains"].as_array().map(Vec::len), Some(1));
    }
    let (status, head, png) = &answers[2];
    assert_eq!(*status, 200, "{head}");
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "{head}");

    let deadline = Instant::now() + Duration::from_secs(10);
    let code = loop {
        if let Some(code) = child.try_wait().expect("wait") {
            break code;
        }
        assert!(Instant::now() < deadline, "no exit after SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(code.success(), "exit status {code}");
    let log = log.join().expect("log reader");
    let served = log
        .iter()
        .filter(|l| {
            l.contains("status=200") && (l.contains("/v1/lenses") || l.contains("/v1/render"))
        })
        .count();
    assert_eq!(served, 3, "{log:?}");
}

/// Sends a whole request on a blocking connection, then reads the answer: `(status,
/// body)`, or the error that cut it short.
fn send_all_then_read(
    addr: std::net::SocketAddr,
    head: String,
    body: Vec<u8>,
) -> Result<(u16, String), String> {
    use std::io::Write;
    let mut s = std::net::TcpStream::connect(addr).map_err(|e| e.to_string())?;
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    s.write_all(head.as_bytes())
        .and_then(|()| s.write_all(&body))
        .map_err(|e| format!("sending: {e}"))?;
    let (status, _, body) = read_response(&mut s);
    Ok((status, String::from_utf8_lossy(&body).into_owned()))
}

/// An answer given before the body is read (413 from the declared length, 503 once the
/// bodies held pass their budget) reaches a client that goes on sending the whole
/// body: the server reads and discards the rest before it closes. Before, it closed at
/// once with megabytes unread, the kernel reset the connection, and the client saw a
/// broken pipe instead of the answer.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_early_answer_reaches_a_client_still_sending() {
    let mut config = test_config();
    config.limits.max_body_bytes = 16 << 20;
    config.limits.max_held_bytes = 1 << 20;
    let server = TestServer::start(config).await;
    let addr = server.addr;
    let cases = [
        (8usize << 20, 503, "request bodies"),
        (20 << 20, 413, "larger than"),
    ];
    for (len, want, needle) in cases {
        let head = format!(
            "POST /v1/lenses HTTP/1.1\r\nhost: x\r\ncontent-type: model/obj\r\n\
             content-length: {len}\r\n\r\n"
        );
        let body = b"v 0 0 0\n".repeat(len / 8);
        let got = tokio::task::spawn_blocking(move || send_all_then_read(addr, head, body))
            .await
            .expect("the client thread");
        let (status, text) = got.unwrap_or_else(|e| panic!("no answer to a {len}-byte body: {e}"));
        assert_eq!(status, want, "{text}");
        assert!(text.contains(needle), "{text}");
    }
    both_routes_answer(&server).await;
    server.stop().await;
}
