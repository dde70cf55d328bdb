#!/usr/bin/env bash
# Runs one of lensfit's fuzz targets under AFL++ for a while, on stable Rust.
#
#   scripts/fuzz.sh TARGET SECONDS     TARGET: obj ply gltf scene trace fit
#   scripts/fuzz.sh build              only install and build (runs can then go side by side)
#
# Installs cargo-afl (which builds its own AFL++) when it is missing, builds the fuzz
# crate in fuzz/ (lensfit's crates instrumented, the dependencies reused), writes the seed corpus
# (fuzz/corpus/TARGET, fuzz/regressions/TARGET and small pieces derived from fixtures/
# and the shared meshes) and fuzzes for SECONDS. Exits 1 when AFL++ found a crash or a
# hang, listing the inputs: minimise one with
#   cargo afl tmin -i CRASH -o fuzz/regressions/TARGET/NAME -- target/release/TARGET
# and it becomes part of the regression corpus that `cargo test --release` replays
# (tests/it/fuzz_corpus.rs).
#
# Environment: LENSFIT_SHARED (the shared folder, default ../shared; required when
# CI=true), FUZZ_TIMEOUT_MS (a run slower than this is a hang, default 3000),
# FUZZ_PROFILE (release or test, below).
set -euo pipefail
cd "$(dirname "$0")/.."

targets="obj ply gltf scene trace fit"
target=${1:-}
seconds=${2:-}
[ "$target" = build ] && seconds=0
if [ -z "$target" ] || [ -z "$seconds" ] || ! [[ " $targets build " == *" $target "* ]] \
  || ! [[ "$seconds" =~ ^[0-9]+$ ]]; then
  echo "usage: scripts/fuzz.sh TARGET SECONDS (TARGET: $targets), or scripts/fuzz.sh build" >&2
  exit 2
fi

afl_version=0.18.2
if ! cargo afl --version 2>/dev/null | grep -q "$afl_version"; then
  echo "fuzz: installing cargo-afl $afl_version (builds AFL++)" >&2
  cargo install --quiet --locked --force cargo-afl --version "$afl_version"
fi

shared=${LENSFIT_SHARED:-../shared}
meshes=""
if [ -d "$shared/meshes" ]; then
  meshes="$shared/meshes"
elif [ "${CI:-}" = "true" ]; then
  echo "fuzz: the shared folder is missing at $shared (CI=true: refusing to go on without it)" >&2
  exit 1
else
  echo "fuzz: no shared meshes at $shared; seeding from fixtures/ only" >&2
fi

# The targets are built over the dependencies the main build has compiled: lensfit's own
# crates alone are instrumented (scripts/afl-rustc). FUZZ_PROFILE picks the profile,
# and with it the build whose dependencies are reused: release (`cargo test --release`,
# the default, as CI does) or test (`cargo test`).
profile=${FUZZ_PROFILE:-release}
case "$profile" in
  release) out=target/release ;;
  test | dev) out=target/debug ;;
  *) echo "fuzz: FUZZ_PROFILE must be release, test or dev" >&2; exit 2 ;;
esac
runtime=$(find "${XDG_DATA_HOME:-$HOME/.local/share}/afl.rs" -path "*/afl.rs-$afl_version/*" \
  -name afl-compiler-rt.o 2>/dev/null | head -n 1)
[ -n "$runtime" ] || { echo "fuzz: AFL++'s runtime (afl-compiler-rt.o) is missing" >&2; exit 1; }
LENSFIT_AFL_RUNTIME=$runtime RUSTC_WORKSPACE_WRAPPER=$PWD/scripts/afl-rustc \
  cargo build --quiet -p lensfit-fuzz --bins --profile "$profile"
bin=$out
[ "$target" = build ] && exit 0
work=target/afl/$target
rm -rf "$work"
mkdir -p "$work/in"
"$bin/seeds" "$work/seeds" fixtures $meshes 2>"$work/seeds.log" || {
  cat "$work/seeds.log" >&2
  exit 1
}
for dir in "fuzz/corpus/$target" "fuzz/regressions/$target" "$work/seeds/$target"; do
  [ -d "$dir" ] && find "$dir" -maxdepth 1 -type f -exec cp {} "$work/in/" \;
done

# AFL++ in a container: no CPU binding, no frequency check, plain log lines.
export AFL_NO_UI=1 AFL_NO_AFFINITY=1 AFL_SKIP_CPUFREQ=1 AFL_FAST_CAL=1
export AFL_I_DONT_CARE_ABOUT_MISSING_CRASHES=1 AFL_SUPPRESS_ERRORS=1
echo "fuzz: $target for ${seconds}s from $(find "$work/in" -type f | wc -l) seeds" >&2
cargo afl fuzz -i "$work/in" -o "$work/out" -V "$seconds" -t "${FUZZ_TIMEOUT_MS:-3000}" \
  -- "$bin/$target" >"$work/afl.log" 2>&1 || {
  tail -n 40 "$work/afl.log" >&2
  echo "fuzz: afl-fuzz failed for $target" >&2
  exit 1
}
stats=$work/out/default/fuzzer_stats
get() { sed -n "s/^$1 *: *//p" "$stats"; }
echo "fuzz: $target: $(get execs_done) runs ($(get execs_per_sec)/s), $(get corpus_count) inputs" \
  "in the queue, $(get bitmap_cvg) of the map, $(get saved_crashes) crashes," \
  "$(get saved_hangs) hangs" >&2
found=$(find "$work/out/default/crashes" "$work/out/default/hangs" -type f ! -name README.txt 2>/dev/null)
if [ -n "$found" ]; then
  echo "fuzz: $target found inputs that crash or hang:" >&2
  echo "$found" >&2
  exit 1
fi
