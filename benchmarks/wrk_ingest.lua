-- wrk script for benchmarks/ingest_wrk.py: each wrk thread sends 1 s batches (1000
-- interval means, JSON) of its share of the drives in turn, one drive per request, each
-- drive's seq and t0 counting up from 0 and WRK_T0 (s). Every answer but a 200 is counted
-- and the first few printed: the run is void unless none came.
local threads = {}

local function slurp(path)
  local f = assert(io.open(path, "rb"))
  local s = f:read("*a")
  f:close()
  return s
end

function setup(thread)
  thread:set("id", #threads)
  table.insert(threads, thread)
end

function init(args)
  va, ia = slurp(os.getenv("WRK_VA")), slurp(os.getenv("WRK_IA"))
  prefix, tbase = os.getenv("WRK_PREFIX"), tonumber(os.getenv("WRK_T0"))
  local ndrives, nthreads = tonumber(os.getenv("WRK_DRIVES")), tonumber(os.getenv("WRK_THREADS"))
  mine, seq, pos, bad = {}, {}, 0, 0
  for k = id, ndrives - 1, nthreads do
    table.insert(mine, k)
    seq[k] = 0
  end
  headers = {["authorization"] = "Bearer " .. os.getenv("WRK_TOKEN"),
             ["content-type"] = "application/json"}
end

function request()
  pos = pos % #mine + 1
  local k = mine[pos]
  local s = seq[k]
  seq[k] = s + 1
  local body = string.format('{"seq":%d,"t0":%.6f,"dt":0.001,"va":', s, tbase + s + 0.001)
    .. va .. ',"ia":' .. ia .. '}'
  return wrk.format("POST", string.format("/api/v1/drives/%s%04d/samples", prefix, k),
                    headers, body)
end

function response(status, headers, body)
  if status ~= 200 then
    bad = bad + 1
    if bad <= 3 then io.stderr:write(status .. " " .. body:sub(1, 300) .. "\n") end
  end
end

function done(summary, latency, requests)
  local refused = 0
  for _, t in ipairs(threads) do refused = refused + t:get("bad") end
  io.write(string.format('{"requests":%d,"refused":%d,"errors":%d,"seconds":%.3f,' ..
                         '"p50_ms":%.3f,"p99_ms":%.3f,"max_ms":%.3f}\n',
    summary.requests, refused, summary.errors.connect + summary.errors.read +
    summary.errors.write + summary.errors.timeout + summary.errors.status,
    summary.duration / 1e6, latency:percentile(50) / 1e3, latency:percentile(99) / 1e3,
    latency.max / 1e3))
end
