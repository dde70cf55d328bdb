//! Environment-map look-ups per second (the renderer's hot path), the fast sRGB encoder,
//! and the cost of building resampled / pre-inverted maps.
//!
//! Run with `cargo bench --bench envmap`. The `*_sample` benches walk 1M directions spread
//! over the sphere in a scrambled order (the worst case: nearly every look-up misses the
//! cache); `*_raster` ones walk a 1024×1024 camera raster with a 120° field of view across
//! three faces, in scanline order, as the renderer does.

use divan::Bencher;
use divan::counter::ItemsCount;
use glam::Vec3;
use lensfit::envmap::color::{linear_to_srgb8, linear_to_srgb8_exact};
use lensfit::envmap::{CubeMap, Environment, Equirect, FIG4_RESOLUTIONS};

fn main() {
    divan::main();
}

const LOOKUPS: usize = 1 << 20;

/// `n` unit directions on a Fibonacci lattice, visited in a scrambled order.
fn directions(n: usize) -> Vec<Vec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut order: Vec<usize> = (0..n).collect();
    // Fixed multiplicative scramble (n is a power of two, the multiplier odd).
    order
        .iter_mut()
        .for_each(|i| *i = i.wrapping_mul(0x9E37_79B1) % n);
    order
        .into_iter()
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - y * y).sqrt();
            let phi = golden * i as f64;
            Vec3::new((r * phi.cos()) as f32, y as f32, (r * phi.sin()) as f32)
        })
        .collect()
}

/// The pixel-centre directions of a 1024×1024 pinhole camera looking at (1, 1, 1) with a
/// 120° field of view, row by row.
fn raster() -> Vec<Vec3> {
    let n = 1024;
    let forward = Vec3::ONE.normalize();
    let right = forward.cross(Vec3::Y).normalize();
    let up = right.cross(forward);
    let half = (60f32).to_radians().tan();
    let mut out = Vec::with_capacity(n * n);
    for j in 0..n {
        for i in 0..n {
            let x = (2.0 * (i as f32 + 0.5) / n as f32 - 1.0) * half;
            let y = (1.0 - 2.0 * (j as f32 + 0.5) / n as f32) * half;
            out.push((forward + x * right + y * up).normalize());
        }
    }
    out
}

fn cube() -> Environment {
    Environment::Cube(CubeMap::grid(256).unwrap_or_default())
}

fn equirect() -> Environment {
    let e = Equirect::from_fn(2048, 1024, |d| d.abs()).unwrap_or_else(|e| panic!("{e}"));
    e.prefilter();
    Environment::Equirect(e)
}

fn sum_samples(env: &Environment, dirs: &[Vec3]) -> Vec3 {
    dirs.iter().fold(Vec3::ZERO, |acc, &d| acc + env.sample(d))
}

fn sum_cones(env: &Environment, dirs: &[Vec3], half: f32) -> Vec3 {
    dirs.iter()
        .fold(Vec3::ZERO, |acc, &d| acc + env.sample_cone(d, half))
}

#[divan::bench]
fn cube_sample(bencher: Bencher) {
    let (env, dirs) = (cube(), directions(LOOKUPS));
    bencher
        .counter(ItemsCount::new(LOOKUPS))
        .bench_local(|| sum_samples(&env, divan::black_box(&dirs)));
}

#[divan::bench]
fn cube_sample_raster(bencher: Bencher) {
    let (env, dirs) = (cube(), raster());
    bencher
        .counter(ItemsCount::new(dirs.len()))
        .bench_local(|| sum_samples(&env, divan::black_box(&dirs)));
}

#[divan::bench]
fn cube_sample_cone_raster(bencher: Bencher) {
    let (env, dirs) = (cube(), raster());
    bencher
        .counter(ItemsCount::new(dirs.len()))
        .bench_local(|| sum_cones(&env, divan::black_box(&dirs), 0.01));
}

#[divan::bench]
fn equirect_sample_raster(bencher: Bencher) {
    let (env, dirs) = (equirect(), raster());
    bencher
        .counter(ItemsCount::new(dirs.len()))
        .bench_local(|| sum_samples(&env, divan::black_box(&dirs)));
}

#[divan::bench(args = [0.002, 0.02, 0.2])]
fn cube_sample_cone(bencher: Bencher, half: f32) {
    let (env, dirs) = (cube(), directions(LOOKUPS));
    bencher
        .counter(ItemsCount::new(LOOKUPS))
        .bench_local(|| sum_cones(&env, divan::black_box(&dirs), half));
}

#[divan::bench]
fn equirect_sample(bencher: Bencher) {
    let (env, dirs) = (equirect(), directions(LOOKUPS));
    bencher
        .counter(ItemsCount::new(LOOKUPS))
        .bench_local(|| sum_samples(&env, divan::black_box(&dirs)));
}

#[divan::bench]
fn equirect_sample_cone(bencher: Bencher) {
    let (env, dirs) = (equirect(), directions(LOOKUPS));
    bencher
        .counter(ItemsCount::new(LOOKUPS))
        .bench_local(|| sum_cones(&env, divan::black_box(&dirs), 0.02));
}

fn srgb_inputs() -> Vec<f32> {
    (0..LOOKUPS).map(|i| i as f32 / LOOKUPS as f32).collect()
}

#[divan::bench]
fn srgb8_fast(bencher: Bencher) {
    let xs = srgb_inputs();
    bencher.counter(ItemsCount::new(LOOKUPS)).bench_local(|| {
        divan::black_box(&xs)
            .iter()
            .map(|&x| u32::from(linear_to_srgb8(x)))
            .sum::<u32>()
    });
}

#[divan::bench]
fn srgb8_exact(bencher: Bencher) {
    let xs = srgb_inputs();
    bencher.counter(ItemsCount::new(LOOKUPS)).bench_local(|| {
        divan::black_box(&xs)
            .iter()
            .map(|&x| u32::from(linear_to_srgb8_exact(x)))
            .sum::<u32>()
    });
}

#[divan::bench(args = FIG4_RESOLUTIONS, sample_count = 5)]
fn resampled_from_256(bencher: Bencher, resolution: usize) {
    let map = CubeMap::grid(256).unwrap_or_default();
    bencher.bench_local(|| map.resampled(resolution).map(|m| m.resolution()));
}

#[divan::bench(args = ["axis", "generic"], sample_count = 5)]
fn inverted_256(bencher: Bencher, kind: &str) {
    let map = CubeMap::grid(256).unwrap_or_default();
    let u = if kind == "axis" {
        Vec3::Y
    } else {
        Vec3::new(0.3, -0.5, 0.8)
    };
    bencher.bench_local(|| map.inverted(u).map(|m| m.resolution()));
}
