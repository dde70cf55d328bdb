#!/usr/bin/env bash
# `lensfit fit` against the Python baseline (trimesh load + numpy/scipy fit,
# ../shared/bench/ref_fit.py) on the same 1M-vertex lens OBJ, timed side by side.
#
#   scripts/bench_fit.sh [RUNS]
#
# Builds the release binary, writes the mesh with `lensfit gen lens` into a temporary
# folder, times both commands with hyperfine (installed with apt-get when missing; a
# loop of /usr/bin/time otherwise) and prints wall and CPU (user + sys) times and their
# ratios. The machine's load is printed before and after: on a shared machine, run it
# when the load is low, repeat it, and quote the spread, not the best run.
#
# Environment: LENSFIT_SHARED (the shared reference folder, default ../shared beside the
# repository), RINGS and SEGMENTS (the tessellation per cap, default 500 × 1000:
# 1,107,002 vertices with the rim), PYTHON (default python3).
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
runs=${1:-5}
shared=${LENSFIT_SHARED:-$root/../shared}
ref=$shared/bench/ref_fit.py
python=${PYTHON:-python3}
rings=${RINGS:-500}
segments=${SEGMENTS:-1000}

[[ -f $ref ]] || { echo "no Python baseline at $ref (set LENSFIT_SHARED)" >&2; exit 1; }
"$python" -c 'import numpy, scipy, trimesh' 2>/dev/null || {
    echo "the baseline needs numpy, scipy and trimesh: $python -m pip install numpy scipy trimesh" >&2
    exit 1
}

cargo build --release --quiet --manifest-path "$root/Cargo.toml" --bin lensfit
bin=$root/target/release/lensfit

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mesh=$tmp/lens.obj
"$bin" gen lens --rho1 0.5 --rho2 -0.4 --thickness 0.7 --aperture 1 \
    --rings "$rings" --segments "$segments" -o "$mesh"
echo "mesh: $(grep -c '^v ' "$mesh") vertices, $(grep -c '^f ' "$mesh") triangles, $(du -h "$mesh" | cut -f1)"
echo "cores: $(nproc); load before: $(cut -d' ' -f1-3 /proc/loadavg)"

# Both must succeed before anything is timed.
"$bin" fit "$mesh" >"$tmp/lensfit.json"
"$python" "$ref" "$mesh" >"$tmp/python.json"

# Where the time goes inside one `lensfit fit` (phase timings logged at debug level,
# in wall milliseconds): on all cores, then on one thread, where on a quiet machine each
# phase's wall time is its CPU time.
phases() {
    RUST_LOG=lensfit=debug "$@" fit "$mesh" 2>&1 >/dev/null |
        sed -e 's/\x1b\[[0-9;]*m//g' -e 's/.*fit timings *//'
}
for _ in 1 2 3; do echo "lensfit phases, all cores: $(phases "$bin")"; done
for _ in 1 2 3; do echo "lensfit phases, one thread: $(phases env RAYON_NUM_THREADS=1 "$bin")"; done

lensfit_cmd="$bin fit $mesh"
python_cmd="$python $ref $mesh"

if ! command -v hyperfine >/dev/null 2>&1; then
    { apt-get install -y hyperfine >/dev/null 2>&1 ||
        sudo -n apt-get install -y hyperfine >/dev/null 2>&1; } || true
fi

summary() {
    # name wall user sys: means in seconds
    awk -v n="$1" -v w="$2" -v u="$3" -v s="$4" \
        'BEGIN { printf "%-8s wall %7.3f s   cpu %7.3f s (user %.3f, sys %.3f)\n", n, w, u + s, u, s }'
}

if command -v hyperfine >/dev/null 2>&1; then
    hyperfine --warmup 1 --runs "$runs" --style basic \
        --export-json "$tmp/times.json" -n lensfit "$lensfit_cmd" -n python "$python_cmd"
    read -r lw lu ls pw pu ps < <("$python" - "$tmp/times.json" <<'EOF'
import json, sys
r = {x["command"]: x for x in json.load(open(sys.argv[1]))["results"]}
print(*(r[n][k] for n in ("lensfit", "python") for k in ("mean", "user", "system")))
EOF
)
else
    echo "hyperfine unavailable: timing with /usr/bin/time, $runs runs each after one warm-up"
    measure() {
        $1 >/dev/null 2>&1
        for _ in $(seq "$runs"); do
            /usr/bin/time -f '%e %U %S' $1 2>&1 >/dev/null | tail -n1
        done | awk '{ w += $1; u += $2; s += $3; printf "  %s: wall %s s, user %s s, sys %s s\n", "'"${2}"'", $1, $2, $3 > "/dev/stderr" }
            END { print w / NR, u / NR, s / NR }'
    }
    read -r lw lu ls < <(measure "$lensfit_cmd" lensfit)
    read -r pw pu ps < <(measure "$python_cmd" python)
fi

echo
summary lensfit "$lw" "$lu" "$ls"
summary python "$pw" "$pu" "$ps"
awk -v lw="$lw" -v lu="$lu" -v ls="$ls" -v pw="$pw" -v pu="$pu" -v ps="$ps" \
    'BEGIN { printf "ratio    wall %.1fx   cpu %.1fx   (python / lensfit)\n", pw / lw, (pu + ps) / (lu + ls) }'
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
