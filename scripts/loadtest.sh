#!/usr/bin/env bash
# Load benchmark of the HTTP service on loopback (issue 5, item 8), bounded in count and time.
#
#   scripts/loadtest.sh [IMAGE.png]      (default: a synthetic 640×480 underwater frame)
#
# 1. builds the release binary (or uses $AQUADEPTH_BIN) and the load generator `oha`
#    (`cargo install oha --locked --no-default-features --features native-tls` if it is missing:
#    oha needs one TLS backend to compile; native-tls links the system OpenSSL, which avoids
#    building aws-lc; loopback uses plain HTTP);
# 2. measures the in-process per-frame cost with `aquadepth bench enhance` / `bench depth`;
# 3. starts `aquadepth serve` on 127.0.0.1 (a free port) and, for POST /enhance and
#    POST /depth (model prior), runs oha at concurrency 1, 4 and 32 (N requests each, capped
#    at $LOADTEST_MAX_S seconds per run);
# 4. restarts the server with a small pool (workers W, queue Q) and runs at 4× its capacity
#    (4·(W+Q) concurrent clients, OVERLOAD_S seconds): accepted requests' p99, rejections'
#    latency and count;
# 5. prints a Markdown report (stdout) and keeps the raw oha JSON in bench-out/loadtest/.
#    Peak RSS is the server's VmHWM from /proc.
#
# During the overload runs (step 4) the server and the generator get one core each when the
# machine has two or more (taskset -c 1 / -c 0; LOADTEST_PIN=0 turns it off): on a 2-core
# machine an unpinned generator, busy sending bodies at 4× the server's capacity, otherwise
# takes CPU time from the server's one worker, and its own scheduling delays would be counted
# as the server's queueing latency. An external client has cores of its own.
#
# Environment: LOADTEST_N (requests per run, default 200), LOADTEST_MAX_S (default 60),
# OVERLOAD_WORKERS (default 1), OVERLOAD_QUEUE (default 4), OVERLOAD_S (seconds per overload
# run, default 5), AQUADEPTH_BIN (skip the release build).
set -euo pipefail
cd "$(dirname "$0")/.."
root="$(pwd)"
out="$root/bench-out/loadtest"
mkdir -p "$out"

N="${LOADTEST_N:-200}"
MAX_S="${LOADTEST_MAX_S:-60}"
OW="${OVERLOAD_WORKERS:-1}"
OQ="${OVERLOAD_QUEUE:-4}"
OVERLOAD_S="${OVERLOAD_S:-5}"

target="${CARGO_TARGET_DIR:-$root/target}"
bin="${AQUADEPTH_BIN:-$target/release/aquadepth}"
if [[ -z "${AQUADEPTH_BIN:-}" ]]; then
    echo "loadtest: building the release binary" >&2
    cargo build --release --quiet >&2
fi
if ! command -v oha >/dev/null 2>&1; then
    echo "loadtest: installing oha (load generator) with cargo" >&2
    cargo install oha --locked --no-default-features --features native-tls >&2
fi
command -v python3 >/dev/null || { echo "loadtest: python3 is needed to summarise results" >&2; exit 1; }

image="${1:-$out/frame-640x480.png}"
if [[ -z "${1:-}" ]]; then
    # A synthetic underwater frame, I = J·exp(−βz) + B·(1 − exp(−βz)), written with the
    # standard library only (zlib + struct).
    python3 - "$image" <<'PY'
import math, struct, sys, zlib
w, h = 640, 480
beta, back = (0.60, 0.12, 0.09), (0.05, 0.45, 0.55)
rows = []
for y in range(h):
    row = bytearray([0])
    for x in range(w):
        fx, fy = x / w, y / h
        z = 1.5 if (0.35 <= fx < 0.65 and 0.4 <= fy < 0.8) else 1.0 + 6.0 * (1.0 - fy)
        c = ((x // 6 + y // 6) % 2)
        alb = (0.35 + 0.4 * c, 0.3 + 0.35 * c, 0.25 + 0.3 * c)
        for k in range(3):
            t = math.exp(-beta[k] * z)
            row.append(max(0, min(255, round((alb[k] * t + back[k] * (1 - t)) * 255))))
    rows.append(bytes(row))
def chunk(tag, data):
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
png += chunk(b"IDAT", zlib.compress(b"".join(rows), 6)) + chunk(b"IEND", b"")
open(sys.argv[1], "wb").write(png)
PY
fi

server_pid=""
stop_server() {
    if [[ -n "$server_pid" ]] && kill -0 "$server_pid" 2>/dev/null; then
        kill -TERM "$server_pid"
        wait "$server_pid" 2>/dev/null || true
    fi
    server_pid=""
}
trap stop_server EXIT

# start_server LOG ARGS...: starts the server on a free loopback port, sets $base, waits for /readyz.
start_server() {
    local log="$1"
    shift
    "${server_prefix[@]}" "$bin" serve --addr 127.0.0.1:0 --log-format json "$@" 2>"$log" &
    server_pid=$!
    local addr=""
    for _ in $(seq 1 600); do
        addr="$(grep -o -m1 'listening on 127.0.0.1:[0-9]*' "$log" | cut -d' ' -f3 || true)"
        [[ -n "$addr" ]] && break
        sleep 0.05
    done
    [[ -n "$addr" ]] || { echo "loadtest: the server did not start; see $log" >&2; exit 1; }
    base="http://$addr"
    for _ in $(seq 1 600); do
        [[ "$(python3 -c 'import sys,urllib.request as u
try: print(u.urlopen(sys.argv[1]).status)
except Exception as e: print(getattr(e, "code", 0))' "$base/readyz")" == 200 ]] && return 0
        sleep 0.1
    done
    echo "loadtest: the server never became ready; see $log" >&2
    exit 1
}

server_prefix=()
gen_prefix=()
pin_overload() {
    if [[ "${LOADTEST_PIN:-1}" != 0 ]] && command -v taskset >/dev/null && (($(nproc) >= 2)); then
        server_prefix=(taskset -c 1)
        gen_prefix=(taskset -c 0)
        echo "loadtest: overload server pinned to CPU 1, generator to CPU 0" >&2
    fi
}

# run NAME URL CONCURRENCY BOUND: BOUND is a request count (`200`) or a duration (`5s`).
run() {
    local name="$1" url="$2" c="$3" bound="$4"
    shift 4 # further arguments go to oha (e.g. `-q RATE`)
    local limit=(-n "$bound")
    [[ "$bound" == *s ]] && limit=(-z "$bound")
    timeout "$((MAX_S + 30))" "${gen_prefix[@]}" oha --no-tui --output-format json --stats-success-breakdown \
        "${limit[@]}" -c "$c" "$@" -m POST -H "content-type: image/png" -D "$image" "$url" \
        >"$out/$name.json"
}

peak_rss_mib() {
    awk '/VmHWM/ {printf "%.0f", $2 / 1024}' "/proc/$server_pid/status"
}

echo "loadtest: in-process figures" >&2
"$bin" bench enhance "$image" --frames 30 >"$out/bench-enhance.json" 2>/dev/null || echo '{}' >"$out/bench-enhance.json"
"$bin" bench depth "$image" --frames 30 >"$out/bench-depth.json" 2>/dev/null || echo '{}' >"$out/bench-depth.json"

echo "loadtest: concurrency 1, 4, 32 (default pools)" >&2
start_server "$out/server.log"
for c in 1 4 32; do
    n=$((c > 1 ? N : N / 2))
    run "enhance-c$c" "$base/enhance" "$c" "$n"
    run "depth-c$c" "$base/depth?model=prior" "$c" "$n"
done
rss_default="$(peak_rss_mib)"
stop_server

capacity=$((OW + OQ))
over=$((4 * capacity))
echo "loadtest: overload, workers $OW, queue $OQ, $over clients" >&2
pin_overload
start_server "$out/server-overload.log" --workers "$OW" --queue-capacity "$OQ"
# Time-bounded: rejections come back in about a millisecond, so a fixed count would be
# spent on them before a few accepted requests finish.
run "depth-overload" "$base/depth?model=prior" "$over" "${OVERLOAD_S}s"
run "enhance-overload" "$base/enhance" "$over" "${OVERLOAD_S}s"
# The closed-loop runs above retry each fast rejection at once (tens of thousands of requests
# a second from a generator on the same cores), which measures the generator as much as the
# server. These offer 4× the pool's throughput as an open-loop rate instead (oha -q), from the
# in-process per-frame cost: 4 · workers · 1000 / total_ms requests per second.
rate_of() {
    python3 -c 'import json,sys; d=json.load(open(sys.argv[1])); print(max(1, round(4 * int(sys.argv[2]) * 1000 / d["total_ms"])))' "$1" "$OW"
}
run "depth-overload-rate" "$base/depth?model=prior" "$over" "${OVERLOAD_S}s" -q "$(rate_of "$out/bench-depth.json")"
run "enhance-overload-rate" "$base/enhance" "$over" "${OVERLOAD_S}s" -q "$(rate_of "$out/bench-enhance.json")"
rss_overload="$(peak_rss_mib)"
stop_server

python3 - "$out" "$rss_default" "$rss_overload" "$OW" "$OQ" "$over" <<'PY'
import json, os, sys
out, rss_d, rss_o, ow, oq, over = sys.argv[1:7]
def load(name):
    with open(os.path.join(out, name + ".json")) as f:
        return json.load(f)
def ms(v):
    return "—" if v is None else f"{v * 1e3:.1f}"
def pct(d, key, p):
    v = (d.get(key) or {}).get(p)
    return v
bench = {k: load("bench-" + k) for k in ("enhance", "depth")}
print("| endpoint | concurrency | requests | req/s | p50 ms | p99 ms | 2xx | 503 |")
print("|---|---:|---:|---:|---:|---:|---:|---:|")
c1 = {}
for ep in ("enhance", "depth"):
    for c in (1, 4, 32):
        d = load(f"{ep}-c{c}")
        s = d["summary"]
        codes = d.get("statusCodeDistribution", {})
        ok = sum(v for k, v in codes.items() if k.startswith("2"))
        lat = d.get("latencyPercentiles", {})
        if c == 1:
            c1[ep] = lat.get("p50")
        print(f"| /{ep} | {c} | {sum(codes.values())} | {s['requestsPerSec']:.1f} | {ms(lat.get('p50'))} | {ms(lat.get('p99'))} | {ok} | {codes.get('503', 0)} |")
print()
print("| in-process (`aquadepth bench`) | total ms/frame | HTTP c=1 p50 ms | overhead |")
print("|---|---:|---:|---:|")
for ep in ("enhance", "depth"):
    t = bench[ep].get("total_ms")
    h = c1.get(ep)
    over_pct = "—" if (t is None or h is None) else f"{(h * 1e3 / t - 1) * 100:+.0f}%"
    print(f"| {ep} | {t if t is not None else '—'} | {ms(h)} | {over_pct} |")
print()
print(f"Overload: workers {ow}, queue {oq} (capacity {int(ow) + int(oq)}), {over} concurrent clients")
print()
# Issue 5's targets: accepted p99 ≤ queue capacity × service time + 50 ms (service time: the
# in-process per-frame total), rejections answered in ≤ 5 ms.
print("| endpoint | requests | accepted | rejected 503 | accepted p50 ms | accepted p99 ms | p99 bound ms | rejected p50 ms | rejected p99 ms |")
print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
for ep in ("depth", "enhance", "depth-rate", "enhance-rate"):
    name = ep.replace("-rate", "-overload-rate") if ep.endswith("-rate") else f"{ep}-overload"
    d = load(name)
    codes = d.get("statusCodeDistribution", {})
    okl = d.get("latencyPercentilesSuccessful", {})
    bad = d.get("latencyPercentilesNotSuccessful", {})
    ok = sum(v for k, v in codes.items() if k.startswith("2"))
    label = f"/{ep[:-5]} (4× rate, open loop)" if ep.endswith("-rate") else f"/{ep} (closed loop)"
    t = bench[ep.replace("-rate", "")].get("total_ms")
    bound = "—" if t is None else f"{int(oq) * t + 50:.0f}"
    print(f"| {label} | {sum(codes.values())} | {ok} | {codes.get('503', 0)} | {ms(okl.get('p50'))} | {ms(okl.get('p99'))} | {bound} | {ms(bad.get('p50'))} | {ms(bad.get('p99'))} |")
print()
print(f"Peak RSS (VmHWM): {rss_d} MiB (default pools), {rss_o} MiB (overload run)")
PY
