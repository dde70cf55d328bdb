//! The fuzz corpora replayed through the fuzz harnesses themselves (`fuzz/src/lib.rs`,
//! compiled in here): every committed seed (`fuzz/corpus/TARGET/`) and every input in
//! the regression corpus (`fuzz/regressions/TARGET/`: what the fuzzer found crashing,
//! minimised, and the hostile inputs of the same kinds found by hand). A harness panics
//! only when lensfit breaks a promise: its own panic, a non-finite number in an answer,
//! a trace direction that is not a unit vector, more domains than allowed.

#[allow(dead_code)]
#[path = "../../fuzz/src/lib.rs"]
mod harness;

use std::path::{Path, PathBuf};

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(entries) => entries
            .map(|e| e.expect("a directory entry").path())
            .filter(|p| p.is_file())
            .collect(),
        Err(e) => panic!("{}: {e}", dir.display()),
    };
    out.sort();
    out
}

/// Runs every file of `corpus/TARGET` through its target's harness; returns how many
/// ran, and panics naming every file whose harness panicked.
fn replay(corpus: &str) -> usize {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz")
        .join(corpus);
    let mut ran = 0;
    let mut failed = Vec::new();
    for target in harness::TARGETS {
        for file in files(&root.join(target)) {
            let bytes = std::fs::read(&file).expect("a corpus file");
            let outcome = std::panic::catch_unwind(|| harness::run(target, &bytes));
            match outcome {
                Ok(known) => assert!(known, "no harness named {target}"),
                Err(e) => {
                    let message = e
                        .downcast_ref::<String>()
                        .map(String::as_str)
                        .or_else(|| e.downcast_ref::<&str>().copied())
                        .unwrap_or("a panic");
                    failed.push(format!("{}: {message}", file.display()));
                }
            }
            ran += 1;
        }
    }
    assert!(
        failed.is_empty(),
        "harnesses panicked on:\n{}",
        failed.join("\n")
    );
    ran
}

#[test]
fn the_regression_corpus_passes_every_harness() {
    let ran = replay("regressions");
    assert!(ran >= 15, "the regression corpus holds {ran} inputs");
}

#[test]
fn the_seed_corpus_passes_every_harness() {
    let ran = replay("corpus");
    assert!(
        ran >= harness::TARGETS.len(),
        "the seed corpus holds {ran} inputs"
    );
}

#[test]
fn every_target_has_a_seed_and_a_binary() {
    let fuzz = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let manifest = std::fs::read_to_string(fuzz.join("Cargo.toml")).expect("fuzz/Cargo.toml");
    for target in harness::TARGETS {
        assert!(
            !files(&fuzz.join("corpus").join(target)).is_empty(),
            "no seed for {target}"
        );
        assert!(
            manifest.contains(&format!("name = \"{target}\"")),
            "no binary for {target}"
        );
        assert!(
            fuzz.join("src/bin").join(format!("{target}.rs")).is_file(),
            "no source for {target}"
        );
    }
    assert!(!harness::run("no-such-target", b""));
}
