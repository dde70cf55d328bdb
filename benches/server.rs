//! The service's fit path, piece by piece and whole: parsing a 3,000-triangle lens
//! uploaded as OBJ, fitting it, serialising the answer, keying the cache, and
//! `POST /v1/lenses` through the router (no socket) with and without a cache hit.
//!
//! `cargo bench --bench server` (release).

use std::sync::OnceLock;

use axum::body::Body;
use axum::http::Request;
use divan::Bencher;
use lensfit::api::request::FitRequest;
use lensfit::mesh::r#gen::{self, LensSpec};
use lensfit::mesh::{Format, LoadLimits, load_bytes_with, write::write_obj};
use lensfit::server::{FitCache, ServerConfig, app};
use tower::ServiceExt;

fn main() {
    divan::main();
}

/// The load test's lens: 16 rings × 43 segments, 3,010 triangles.
fn obj_3k() -> &'static str {
    static TEXT: OnceLock<String> = OnceLock::new();
    TEXT.get_or_init(|| {
        let spec = LensSpec {
            rho1: 0.5,
            rho2: -0.25,
            thickness: 0.6,
            aperture: 1.0,
        };
        write_obj(&r#gen::lens(&spec, 16, 43).expect("valid lens"))
    })
}

#[divan::bench]
fn parse_obj_3k() -> lensfit::mesh::Mesh {
    load_bytes_with(
        divan::black_box(obj_3k().as_bytes()),
        Format::Obj,
        &LoadLimits::UNLIMITED,
    )
    .expect("parses")
}

#[divan::bench]
fn fit_3k(bencher: Bencher) {
    let mesh =
        load_bytes_with(obj_3k().as_bytes(), Format::Obj, &LoadLimits::UNLIMITED).expect("parses");
    bencher.bench(|| {
        FitRequest::default()
            .fit(divan::black_box(&mesh))
            .expect("fits")
    });
}

#[divan::bench]
fn serialise_fit_3k(bencher: Bencher) {
    let mesh =
        load_bytes_with(obj_3k().as_bytes(), Format::Obj, &LoadLimits::UNLIMITED).expect("parses");
    let response = FitRequest::default().fit(&mesh).expect("fits");
    bencher.bench(|| serde_json::to_vec(divan::black_box(&response)).expect("serialises"));
}

#[divan::bench]
fn cache_key_3k(bencher: Bencher) {
    let cache = FitCache::new(1 << 20);
    bencher.bench(|| cache.key(&[b"OBJ", divan::black_box(obj_3k().as_bytes())]));
}

fn post_fit(router: &axum::Router, body: String) -> u16 {
    let req = Request::builder()
        .method("POST")
        .uri("/v1/lenses")
        .header("content-type", "model/obj")
        .body(Body::from(body))
        .expect("request");
    let rt = runtime();
    rt.block_on(async {
        router
            .clone()
            .oneshot(req)
            .await
            .expect("answer")
            .status()
            .as_u16()
    })
}

fn runtime() -> &'static tokio::runtime::Runtime {
    static RT: OnceLock<tokio::runtime::Runtime> = OnceLock::new();
    RT.get_or_init(|| {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .expect("runtime")
    })
}

/// The whole route on a cache hit (the same body every time).
#[divan::bench]
fn route_fit_3k_cached(bencher: Bencher) {
    let router = app(&ServerConfig::default());
    assert_eq!(post_fit(&router, obj_3k().to_string()), 200);
    bencher
        .with_inputs(|| obj_3k().to_string())
        .bench_values(|body| post_fit(&router, body));
}

/// The whole route on a cache miss (each body differs by a trailing comment).
#[divan::bench]
fn route_fit_3k_uncached(bencher: Bencher) {
    let router = app(&ServerConfig {
        cache_bytes: 0,
        ..ServerConfig::default()
    });
    let n = std::sync::atomic::AtomicU64::new(0);
    bencher
        .with_inputs(|| {
            let n = n.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            format!("{}# {n}\n", obj_3k())
        })
        .bench_values(|body| post_fit(&router, body));
}
