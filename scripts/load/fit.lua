-- wrk script: POST a mesh to /v1/lenses.
-- LOAD_MESH: the OBJ file. LOAD_UNIQUE=1: every request gets its own trailing comment, so
-- each one is a real fit (no cache hit); otherwise all but the first are cache hits.
-- LOAD_RUN names the run inside those comments, so that two runs never send the same body.
local path = assert(os.getenv("LOAD_MESH"), "set LOAD_MESH")
local unique = os.getenv("LOAD_UNIQUE") == "1"
local run = os.getenv("LOAD_RUN") or "run"
local f = assert(io.open(path, "rb"))
local mesh = f:read("*a")
f:close()

local threads = {}
local next_id = 0
function setup(thread)
  next_id = next_id + 1
  thread:set("tid", next_id)
  table.insert(threads, thread)
end

local counter = 0
local headers = { ["Content-Type"] = "model/obj" }
function request()
  local body = mesh
  if unique then
    counter = counter + 1
    body = mesh .. "# request " .. run .. "-" .. tid .. "-" .. counter .. "\n"
  end
  return wrk.format("POST", "/v1/lenses", headers, body)
end

function done(summary, latency, requests)
  local e = summary.errors
  io.write(string.format(
    "RESULT requests=%d duration_s=%.2f rps=%.1f p50_ms=%.2f p90_ms=%.2f p99_ms=%.2f max_ms=%.2f " ..
    "non2xx=%d connect=%d read=%d write=%d timeout=%d\n",
    summary.requests, summary.duration / 1e6, summary.requests / (summary.duration / 1e6),
    latency:percentile(50) / 1e3, latency:percentile(90) / 1e3, latency:percentile(99) / 1e3,
    latency.max / 1e3, e.status, e.connect, e.read, e.write, e.timeout))
end
