//! The OBJ reader's coordinate parsing alone: every `v` and `vn` coordinate of a
//! real OBJ file (`../shared/meshes`) and of a `write_obj` sphere (shortest
//! round-trip digits, up to 17 significant), each token followed by a line end as in
//! a file, read as `mesh::obj` reads it (`fast_float2::parse_partial`, the token's end
//! checked) and, for scale, by `str::parse`. `docs/obj.md` has the figures that chose
//! fast-float2 over a hand-written parser. `cargo bench --bench obj_floats` (release;
//! reads `../shared`).

use std::path::PathBuf;

fn main() {
    divan::main();
}

/// Coordinate tokens, one a line, and where each starts.
struct Tokens {
    text: Vec<u8>,
    starts: Vec<usize>,
}

fn tokens_of(obj: &[u8]) -> Tokens {
    let mut text = Vec::new();
    let mut starts = Vec::new();
    for line in obj.split(|&b| b == b'\n') {
        let mut words = line
            .split(|b| b.is_ascii_whitespace())
            .filter(|w| !w.is_empty());
        if matches!(words.next(), Some(b"v" | b"vn")) {
            for w in words.take(3) {
                starts.push(text.len());
                text.extend_from_slice(w);
                text.push(b'\n');
            }
        }
    }
    Tokens { text, starts }
}

fn shared_obj(name: &str) -> Tokens {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/meshes");
    let path = dir.join(name);
    let bytes = std::fs::read(&path)
        .unwrap_or_else(|e| panic!("{} (the shared mesh set): {e}", path.display()));
    tokens_of(&bytes)
}

/// A 250k-vertex UV sphere as `write_obj` writes it.
fn sphere() -> Tokens {
    use std::f64::consts::PI;
    let (rings, segments) = (500, 500);
    let mut obj = String::new();
    for i in 0..rings {
        let theta = PI * (i as f64 + 0.5) / rings as f64;
        for j in 0..segments {
            let phi = 2.0 * PI * j as f64 / segments as f64;
            let p = [
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            ];
            obj.push_str(&format!("v {} {} {}\n", p[0], p[1], p[2]));
        }
    }
    tokens_of(obj.as_bytes())
}

const INPUTS: &[&str] = &["ogre.obj", "nefertiti.obj", "write_obj-sphere"];

fn input(name: &str) -> Tokens {
    match name {
        "write_obj-sphere" => sphere(),
        file => shared_obj(file),
    }
}

fn counted(bencher: divan::Bencher, name: &str, parse: fn(&[u8], usize) -> f64) {
    let t = input(name);
    bencher
        .counter(divan::counter::ItemsCount::new(t.starts.len()))
        .bench(|| {
            t.starts
                .iter()
                .map(|&s| parse(divan::black_box(&t.text), s))
                .sum::<f64>()
        });
}

#[divan::bench(args = INPUTS)]
fn fast_float2_partial(bencher: divan::Bencher, name: &str) {
    counted(bencher, name, |text, s| {
        let rest = text.get(s..).unwrap_or_default();
        match fast_float2::parse_partial::<f64, _>(rest) {
            // The token must end where a coordinate ends, as in the reader.
            Ok((v, n)) if matches!(rest.get(n), None | Some(b'\n' | b' ' | b'\t' | b'\r')) => v,
            _ => f64::NAN,
        }
    });
}

#[divan::bench(args = INPUTS)]
fn std_parse(bencher: divan::Bencher, name: &str) {
    counted(bencher, name, |text, s| {
        let rest = text.get(s..).unwrap_or_default();
        let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        std::str::from_utf8(&rest[..end])
            .ok()
            .and_then(|t| t.parse().ok())
            .unwrap_or(f64::NAN)
    });
}
