#!/usr/bin/env bash
# Throughput of `aquadepth client` against the in-process rate (issue 14's goals).
#
#   scripts/client-bench.sh IMAGE [FRAMES] [WORKERS]     (FRAMES copies of IMAGE, default 40; WORKERS default 1)
#
# For each enhancement method in $METHODS (default "fusion none": the service's default, and
# decode + encode only, where per-request overhead weighs most):
#   1. in-process rate: `aquadepth bench enhance IMAGE --method M --frames FRAMES`, per-frame
#      total (decode + enhance + encode) → WORKERS / total frames per second;
#   2. `aquadepth serve --workers WORKERS` on a free port and `aquadepth client enhance
#      --concurrency WORKERS --method M` over the FRAMES copies → its frames_per_second;
#   3. the same through `--workers 1 --queue-capacity 1` at --concurrency 4 (overload):
#      requests sent / frames and frames lost.
# The server first gets one untimed client pass (its warm-up, as `bench enhance` has its own).
# Runs 1 and 2 alternate $REPEATS times (default 3) so both see the same machine; the script
# prints one JSON line per run and the median ratio. $AHEAD (default 1) is the client's
# --ahead. Uses $AQUADEPTH_BIN (default
# target/release/aquadepth).
set -euo pipefail
cd "$(dirname "$0")/.."
img="${1:?usage: scripts/client-bench.sh IMAGE [FRAMES] [WORKERS]}"
frames="${2:-40}"
workers="${3:-1}"
bin="${AQUADEPTH_BIN:-target/release/aquadepth}"
methods="${METHODS:-fusion none}"
repeats="${REPEATS:-3}"
# Requests uploaded ahead of the --concurrency being worked on (the client's --ahead).
ahead="${AHEAD:-1}"
tmp="$(mktemp -d)"
server_pid=""
cleanup() { [ -n "$server_pid" ] && kill "$server_pid" 2>/dev/null; rm -rf "$tmp"; }
trap cleanup EXIT

mkdir -p "$tmp/in"
ext="${img##*.}"
for i in $(seq -w 1 "$frames"); do cp "$img" "$tmp/in/f$i.$ext"; done

# Sets $url and $server_pid (not in a command substitution: that would wait for the server).
start_server() {
  "$bin" serve --addr 127.0.0.1:0 "$@" >/dev/null 2>"$tmp/server.log" &
  server_pid=$!
  for _ in $(seq 1 600); do
    addr="$(grep -o 'listening on [0-9.:]*' "$tmp/server.log" | head -1 | cut -d' ' -f3 || true)"
    if [ -n "$addr" ] && curl -sf "http://$addr/readyz" >/dev/null; then url="http://$addr"; return; fi
    sleep 0.1
  done
  echo "server did not start" >&2; cat "$tmp/server.log" >&2; exit 1
}
stop_server() { kill "$server_pid"; wait "$server_pid" 2>/dev/null || true; server_pid=""; }

for m in $methods; do
  start_server --workers "$workers"
  # One untimed pass first: `bench enhance` leaves out its warm-up frames, so the fresh
  # server gets its warm-up (first allocations, page faults) outside the timed runs too.
  "$bin" client enhance --server "$url" --concurrency "$workers" --method "$m" -o "$tmp/warm" "$tmp/in" >/dev/null 2>&1
  rm -rf "$tmp/warm"
  for r in $(seq 1 "$repeats"); do
    bench="$("$bin" bench enhance "$img" --method "$m" --frames "$frames")"
    rm -rf "$tmp/out"
    client="$("$bin" client enhance --server "$url" --concurrency "$workers" --ahead "$ahead" --method "$m" -o "$tmp/out" "$tmp/in" 2>/dev/null)"
    python3 - "$m" "$workers" "$bench" "$client" <<'PY'
import json, sys
m, w, b, c = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3]), json.loads(sys.argv[4])
inproc = w * 1000.0 / b["total_ms"]
print(json.dumps({"method": m, "workers": w, "frame": f'{b["width"]}x{b["height"]}',
                  "in_process_fps": round(inproc, 2), "client_fps": round(c["frames_per_second"], 2),
                  "ratio": round(c["frames_per_second"] / inproc, 3), "requests": c["requests"], "done": c["done"]}))
PY
  done
  stop_server
done

start_server --workers 1 --queue-capacity 1
rm -rf "$tmp/out"
over="$("$bin" client enhance --server "$url" --concurrency 4 -o "$tmp/out" "$tmp/in" 2>/dev/null)" || true
python3 - "$frames" "$over" "$(ls "$tmp/out" | wc -l)" <<'PY'
import json, sys
n, c, written = int(sys.argv[1]), json.loads(sys.argv[2]), int(sys.argv[3])
print(json.dumps({"overload": "workers 1, queue 1, concurrency 4", "frames": n, "written": written,
                  "lost": n - written, "requests": c["requests"], "retries": c["retries"],
                  "requests_per_frame": round(c["requests"] / n, 3), "failed": len(c["failed"]),
                  "client_fps": round(c["frames_per_second"], 2)}))
PY
stop_server
