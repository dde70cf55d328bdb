#!/usr/bin/env bash
# Load test of lensfit's HTTP service on loopback: concurrent fits and renders with wrk
# for DURATION seconds against the release binary, then requests per second, p50/p99
# latency, errors, and the server's memory (VmRSS over time, VmHWM at the end).
#
#   scripts/load.sh                      # 30 s, 32 fit connections, 2 render connections
#   DURATION=10 FIT_CONNECTIONS=8 scripts/load.sh
#   UNIQUE=0 scripts/load.sh             # the same mesh every time: cache hits after the first
#
# By default every fit request carries a distinct trailing comment, so each one is a real
# fit of the mesh rather than a cache hit. Exits non-zero if any request failed.
set -euo pipefail
cd "$(dirname "$0")/.."

DURATION=${DURATION:-30}
FIT_CONNECTIONS=${FIT_CONNECTIONS:-32}
RENDER_CONNECTIONS=${RENDER_CONNECTIONS:-2}
UNIQUE=${UNIQUE:-1}
# A lens of about 3,000 triangles: 2 caps × segments × (2 × rings − 1) plus the rim bands.
RINGS=${RINGS:-16}
SEGMENTS=${SEGMENTS:-43}
SCENE=${SCENE:-fixtures/demo-scene.json}
# A small cache (about 700 fit answers of this mesh), so that it fills within the first
# seconds and evicts for the rest of the run when every fit is new: memory must stay flat.
CACHE_BYTES=${CACHE_BYTES:-$((2 << 20))}

if ! command -v wrk >/dev/null 2>&1; then
  echo "load: installing wrk from the distribution's packages" >&2
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo=sudo
  $sudo apt-get install -y wrk >/dev/null 2>&1 ||
    { $sudo apt-get update >/dev/null && $sudo apt-get install -y wrk >/dev/null; }
fi

cargo build --release --quiet
bin=target/release/lensfit
work=$(mktemp -d)
server=""
sampler=""
cleanup() {
  [ -n "$sampler" ] && kill "$sampler" 2>/dev/null || true
  [ -n "$server" ] && kill "$server" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT

"$bin" gen lens --rho1 0.5 --rho2 -0.25 --thickness 0.6 --aperture 1 \
  --rings "$RINGS" --segments "$SEGMENTS" -o "$work/lens.obj"
triangles=$(grep -c '^f ' "$work/lens.obj")

LENSFIT_CACHE_BYTES=$CACHE_BYTES "$bin" serve --addr 127.0.0.1:0 2>"$work/server.log" &
server=$!
url=""
for _ in $(seq 1 100); do
  url=$(sed -n 's/^lensfit listening on \(http:[^ ]*\)$/\1/p' "$work/server.log")
  [ -n "$url" ] && break
  sleep 0.1
done
[ -n "$url" ] || { cat "$work/server.log" >&2; echo "load: the server did not start" >&2; exit 1; }

rss_kib() { awk '/^VmRSS:/ { print $2 }' "/proc/$server/status"; }
hwm_kib() { awk '/^VmHWM:/ { print $2 }' "/proc/$server/status"; }
# CPU time of the server (user + system), in clock ticks: how much of the machine it got.
cpu_ticks() { awk '{ print $14 + $15 }' "/proc/$server/stat"; }

# Warm-up: the first fit and render of a process pay for page faults and pool start-up.
LOAD_MESH="$work/lens.obj" LOAD_UNIQUE=1 LOAD_RUN=warmup wrk -t1 -c2 -d2s -s scripts/load/fit.lua "$url" >/dev/null
LOAD_SCENE="$SCENE" wrk -t1 -c1 -d2s -s scripts/load/render.lua "$url" >/dev/null
rss_start=$(rss_kib)
cpu_start=$(cpu_ticks)

(
  while kill -0 "$server" 2>/dev/null; do
    rss_kib >>"$work/rss.txt"
    sleep 1
  done
) &
sampler=$!

LOAD_MESH="$work/lens.obj" LOAD_UNIQUE=$UNIQUE LOAD_RUN=measured \
  wrk -t2 -c"$FIT_CONNECTIONS" -d"${DURATION}s" --timeout 10s -s scripts/load/fit.lua "$url" \
  >"$work/fit.txt" &
fits=$!
if [ "$RENDER_CONNECTIONS" -gt 0 ]; then
  LOAD_SCENE="$SCENE" \
    wrk -t1 -c"$RENDER_CONNECTIONS" -d"${DURATION}s" --timeout 30s -s scripts/load/render.lua "$url" \
    >"$work/render.txt" &
  renders=$!
  wait "$renders"
else
  echo "RESULT none" >"$work/render.txt"
fi
wait "$fits"

hwm=$(hwm_kib)
cpu_end=$(cpu_ticks)
health=$(curl -s "$url/healthz" || echo unavailable)
rss_end=$(rss_kib)
kill "$sampler" 2>/dev/null || true
sampler=""
samples=$(tr '\n' ' ' <"$work/rss.txt")
n=$(wc -l <"$work/rss.txt")
third=$(sed -n "$((n / 3 > 0 ? n / 3 : 1))p" "$work/rss.txt")
fit=$(grep '^RESULT' "$work/fit.txt" | sed 's/^RESULT //')
render=$(grep '^RESULT' "$work/render.txt" | sed 's/^RESULT //')
logged=$(grep -c 'status=' "$work/server.log" || true)

cores=$(nproc)
tck=$(getconf CLK_TCK)
fit_requests=$(sed -n 's/.*requests=\([0-9]*\).*/\1/p' <<<"$fit")
render_requests=$(sed -n 's/.*requests=\([0-9]*\).*/\1/p' <<<"$render")
cpu=$(awk -v a="$cpu_start" -v b="$cpu_end" -v t="$tck" -v d="$DURATION" \
  -v n="$((fit_requests + ${render_requests:-0}))" \
  'BEGIN { s = (b - a) / t; printf "%.1f CPU-s, %.2f cores on average, %.2f CPU-ms per request (fits and renders together)", s, s / d, 1000 * s / n }')
cat <<REPORT
lensfit load test: ${DURATION} s on ${cores} cores, loopback, release build
  mesh:    ${triangles}-triangle lens (OBJ, $(wc -c <"$work/lens.obj") bytes), $([ "$UNIQUE" = 1 ] && echo "every fit a cache miss" || echo "the same body: cache hits")
  fits:    ${FIT_CONNECTIONS} connections: ${fit}
  renders: ${RENDER_CONNECTIONS} connections, ${SCENE}: ${render}
  memory:  VmRSS ${rss_start} KiB after warm-up, ${third} KiB at a third, ${rss_end} KiB at the end; VmHWM ${hwm} KiB
  rss/s:   ${samples}
  cpu:     the server used ${cpu}; load average $(cut -d' ' -f1-3 /proc/loadavg) at the end
  health:  ${health}
  log:     ${logged} request lines
REPORT

errors=0
checked=("$fit")
[ "$RENDER_CONNECTIONS" -gt 0 ] && checked+=("$render")
for line in "${checked[@]}"; do
  for key in non2xx connect read write timeout; do
    v=$(sed -n "s/.*\b$key=\([0-9]*\).*/\1/p" <<<"$line")
    [ "${v:-1}" = 0 ] || errors=1
  done
done
[ "$errors" = 0 ] || { echo "load: some requests failed" >&2; exit 1; }
