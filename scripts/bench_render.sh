#!/usr/bin/env bash
# Times whole `lensfit render` processes (mesh loading, fitting, rendering, PNG encoding)
# for `paraxial-lens` and `ray-traced` side by side, on the same scene, resolution and
# samples per pixel, and prints the ratio.
#
# The scene: a 108,192-triangle biconvex lens mesh (74 rings × 336 segments per cap)
# squashed by 12% across and tilted, so the renderer has to fit a lens to it, 512×512 in
# front of the procedural grid, at the scene's default samples per pixel (1) unless
# SPP is set. This is the scene of `benches/render.rs`.
#
# Usage: scripts/bench_render.sh [RUNS]
# Env: SPP=n (samples per pixel), LENSFIT=path/to/binary (skip the build),
#      NO_HYPERFINE=1 (time with a loop of /usr/bin/time instead of hyperfine).
set -euo pipefail

runs="${1:-10}"
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="${LENSFIT:-$root/target/release/lensfit}"
if [[ -z "${LENSFIT:-}" ]]; then
    (cd "$root" && cargo build --release --quiet)
fi

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

"$bin" gen lens --rho1 0.5 --rho2 -0.45 --thickness 0.7 --aperture 1.0 \
    --rings 74 --segments 336 -o "$work/lens.obj"
# The bench's placement: p' = R · diag(1, 0.88, 1) · p, R = Rz(0) · Ry(0.35) · Rx(0.25)
# (nalgebra's from_euler_angles(roll = 0.25, pitch = 0.35, yaw = 0)).
awk -v r=0.25 -v p=0.35 '
    BEGIN { cr = cos(r); sr = sin(r); cp = cos(p); sp = sin(p) }
    $1 == "v" {
        x = $2; y = $3 * 0.88; z = $4
        y1 = cr * y - sr * z; z1 = sr * y + cr * z
        printf "v %.17g %.17g %.17g\n", cp * x + sp * z1, y1, -sp * x + cp * z1
        next
    }
    { print }
' "$work/lens.obj" >"$work/mesh.obj"
triangles="$(grep -c '^f ' "$work/mesh.obj")"

spp_field=""
if [[ -n "${SPP:-}" ]]; then spp_field="\"spp\": $SPP,"; fi
cat >"$work/scene.json" <<JSON
{ "camera": {"position": [0, 0, 5], "look_at": [0, 0, 0], "up": [0, 1, 0],
             "fov_y_deg": 30, "width": 512, "height": 512},
  "environment": {"kind": "grid", "resolution": 256},
  "objects": [ {"shape": {"mesh": {"path": "mesh.obj"}}, "material": {"glass": {"ior": 1.5}}} ],
  $spp_field
  "refraction": "paraxial-lens" }
JSON

para=("$bin" render "$work/scene.json" --refraction paraxial-lens -o "$work/paraxial.png")
traced=("$bin" render "$work/scene.json" --refraction ray-traced -o "$work/traced.png")

echo "scene: $triangles triangles, 512x512, spp ${SPP:-default (1)}, $(nproc) cores"
echo "load before: $(uptime)"

if [[ -z "${NO_HYPERFINE:-}" ]] && ! command -v hyperfine >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
    (apt-get install -y -qq hyperfine >/dev/null 2>&1) || true
fi

if [[ -z "${NO_HYPERFINE:-}" ]] && command -v hyperfine >/dev/null 2>&1; then
    hyperfine --warmup 2 --runs "$runs" --style basic \
        --export-json "$work/times.json" \
        -n paraxial-lens "${para[*]}" -n ray-traced "${traced[*]}"
    # hyperfine's JSON: results[i].median in seconds.
    read -r tp tt < <(python3 -c '
import json, sys
r = json.load(open(sys.argv[1]))["results"]
print(r[0]["median"], r[1]["median"])' "$work/times.json")
else
    median() { sort -g | awk '{ a[NR] = $1 } END { print (NR % 2 ? a[(NR + 1) / 2] : (a[NR / 2] + a[NR / 2 + 1]) / 2) }'; }
    time_runs() {
        for _ in $(seq "$runs"); do
            /usr/bin/time -f %e "$@" 2>&1 >/dev/null | tail -n 1
        done | median
    }
    "${para[@]}" && "${traced[@]}" # warm-up
    tp="$(time_runs "${para[@]}")"
    tt="$(time_runs "${traced[@]}")"
fi

echo "load after: $(uptime)"
awk -v p="$tp" -v t="$tt" 'BEGIN {
    printf "median wall time: paraxial-lens %.4f s, ray-traced %.4f s, ratio %.2fx\n", p, t, t / p
}'
