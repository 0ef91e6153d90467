#!/usr/bin/env bash
# A live source end to end, with the default settings: renders a 1920×1080 30 fps H.264 test
# clip (ffmpeg's testsrc2, so no data leaves this script), sends it as MPEG-TS over UDP on
# loopback to `aquadepth serve --source cam=udp://…` (mode depth), and reports
#   - seconds from the sender's start to `live`,
#   - frames processed per second (`fps_out`), beside `bench depth` on one decoded frame of
#     the same clip in the same run (the in-process baseline),
#   - seconds to recover after the sender is killed for OUTAGE_S (default 8: ffmpeg still
#     listening) and for 25 s (past twice the stall time: ffmpeg restarted meanwhile),
#   - that /healthz answered throughout.
# Usage: tools/source_check.sh [target/release/aquadepth]
set -euo pipefail
BIN="${1:-target/release/aquadepth}"
work="$(mktemp -d)"
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$work"' EXIT
port=$((20000 + RANDOM % 20000))
addr="127.0.0.1:$((40000 + RANDOM % 20000))"
ffmpeg -y -hide_banner -loglevel error -f lavfi -i testsrc2=size=1920x1080:rate=30 -t 20 \
    -c:v libx264 -preset veryfast -pix_fmt yuv420p -g 30 "$work/clip.mp4"
ffmpeg -y -hide_banner -loglevel error -i "$work/clip.mp4" -frames:v 1 "$work/frame.png"
baseline="$("$BIN" bench depth "$work/frame.png" --frames 30 2>/dev/null | tail -n 1)"

"$BIN" serve --addr "$addr" --source "cam=udp://127.0.0.1:$port" >"$work/server.log" 2>&1 &
until curl -sf "http://$addr/readyz" >/dev/null; do sleep 0.1; done
field() { curl -s "http://$addr/sources/cam" | python3 -c "import json,sys; print(json.load(sys.stdin)['$1'])"; }
send() { ffmpeg -hide_banner -loglevel error -re -stream_loop -1 -i "$work/clip.mp4" -c copy \
    -f mpegts "udp://127.0.0.1:$port?pkt_size=1316" & sender=$!; }
since() { python3 -c "import time; print(round(time.time() - $1, 2))"; }
now() { python3 -c "import time; print(time.time())"; }

t=$(now); send
until [ "$(field state)" = live ]; do sleep 0.1; done
echo "live after $(since "$t") s"
sleep 6
echo "fps_out $(field fps_out) latency_ms $(field latency_ms) (1920x1080, mode depth)"
echo "bench depth on one frame of the clip: $baseline"
for outage in "${OUTAGE_S:-8}" 25; do
    kill "$sender"; wait "$sender" 2>/dev/null || true
    sleep "$outage"
    echo "after a ${outage} s outage: $(field state), restarts $(field restarts)"
    before=$(field frames_processed)
    t=$(now); send
    until [ "$(field frames_processed)" -gt "$((before + 2))" ]; do sleep 0.1; done
    echo "recovered $(since "$t") s after the sender returned"
done
curl -sf -o /dev/null "http://$addr/healthz" && echo "healthz 200 throughout"
