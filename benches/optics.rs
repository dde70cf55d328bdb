//! Rays per second through the optics core, single core: exact and paraxial traces
//! through a thick lens, one refraction, and one `lensfit trace` line (parse, trace,
//! serialise). Run with `cargo bench --bench optics`.

use divan::Bencher;
use divan::counter::ItemsCount;
use lensfit::math::{Vec2, Vec3};
use lensfit::optics::ThickLens;
use lensfit::optics::snell::refract;
use lensfit::optics::trace::{Ray, TraceOptions, trace_exact, trace_paraxial};

fn main() {
    divan::main();
}

const N: usize = 4096;

fn lens() -> ThickLens {
    ThickLens {
        rho1: 1.0,
        rho2: -1.0,
        thickness: 0.2,
        ior: 1.5,
        aperture: Some(0.43),
    }
}

/// A fixed fan of rays over the aperture (scanline order, as a renderer issues them).
fn rays() -> Vec<Ray> {
    let side = (N as f64).sqrt() as usize;
    (0..N)
        .map(|i| {
            let (u, v) = ((i % side) as f64, (i / side) as f64);
            let x = 0.4 * (2.0 * u / side as f64 - 1.0);
            let y = 0.4 * (2.0 * v / side as f64 - 1.0);
            let d = Vec3::new(-0.05 * x, 0.02, 1.0).normalize();
            Ray {
                height: Vec2::new(x, y),
                direction: d,
            }
        })
        .collect()
}

#[divan::bench]
fn exact(bencher: Bencher) {
    let l = lens();
    let rs = rays();
    let opts = TraceOptions::default();
    bencher.counter(ItemsCount::new(N)).bench(|| {
        let mut acc = 0.0;
        for r in &rs {
            acc += trace_exact(divan::black_box(&l), r, &opts).direction.z;
        }
        acc
    });
}

#[divan::bench]
fn paraxial(bencher: Bencher) {
    let l = lens();
    let rs = rays();
    bencher.counter(ItemsCount::new(N)).bench(|| {
        let mut acc = 0.0;
        for r in &rs {
            acc += trace_paraxial(divan::black_box(&l), r).direction.z;
        }
        acc
    });
}

#[divan::bench]
fn paraxial_precomputed(bencher: Bencher) {
    let l = lens();
    let m = l.transfer();
    let rs = rays();
    bencher.counter(ItemsCount::new(N)).bench(|| {
        let mut acc = 0.0;
        for r in &rs {
            acc +=
                lensfit::optics::trace::trace_paraxial_with(divan::black_box(&m), l.thickness, r)
                    .direction
                    .z;
        }
        acc
    });
}

#[divan::bench]
fn refract_one_interface(bencher: Bencher) {
    let rs = rays();
    let n = Vec3::new(0.1, -0.2, 1.0).normalize();
    bencher.counter(ItemsCount::new(N)).bench(|| {
        let mut acc = 0.0;
        for r in &rs {
            acc += refract(&r.direction, divan::black_box(&n), 1.0, 1.5)
                .direction()
                .z;
        }
        acc
    });
}

#[divan::bench]
fn cli_line(bencher: Bencher) {
    let lines: Vec<String> = rays()
        .iter()
        .map(|r| {
            format!(
                r#"{{"lens":{{"rho1":1,"rho2":-1,"thickness":0.2,"ior":1.5,"aperture":0.43}},"ray":{{"height":[{},{}],"direction":[{},{},{}]}},"model":"exact"}}"#,
                r.height.x, r.height.y, r.direction.x, r.direction.y, r.direction.z
            )
        })
        .collect();
    let mut out = Vec::with_capacity(1 << 20);
    bencher.counter(ItemsCount::new(N)).bench_local(|| {
        out.clear();
        for l in &lines {
            lensfit::api::trace::answer_line(l.as_bytes(), &mut out);
        }
        out.len()
    });
}
