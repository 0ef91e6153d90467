#!/usr/bin/env python3
"""Live-stream latency and console-page benchmark (issue 13 goals).

Starts `aquadepth serve` on 127.0.0.1 (one CPU worker by default), renders a synthetic
640x480 underwater scene (I = J*exp(-b*z) + B*(1 - exp(-b*z)), nothing from a dataset), and:

1. measures the single-frame service time over /stream closed-loop (send a frame, wait for
   its answer, repeat) -- the baseline of the same run;
2. offers frames open-loop at each rate in --rates (frames per second; 0 = as fast as the
   socket takes them) for --seconds, and reports the latency from "frame sent" to "answer
   received" (p50 / p95 / max), as a multiple of the baseline, plus answered and dropped
   counts: with latest-frame-wins the latency must stay within 2x the baseline at any rate;
3. fetches the console page and its assets (bytes, time), and with --browser loads the page
   in headless Chromium over chromedriver's WebDriver HTTP API and reads its navigation
   timing (DOMContentLoaded, load).

Prints one JSON object per measurement. Needs `pip install websockets`.

    scripts/stream_bench.py --binary target/release/aquadepth --query 'refine=guided'
"""

import argparse
import io
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

import numpy as np
from PIL import Image
from websockets.sync.client import connect


def scene(w, h):
    """A sloping sea floor (7 m at the top, 1 m at the bottom) with a box at 1.5 m, a checker
    albedo, rendered through water with a blue-green cast."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    fx, fy = x / w, y / h
    z = 1.0 + 6.0 * (1.0 - fy)
    z[(fx >= 0.35) & (fx < 0.65) & (fy >= 0.4) & (fy < 0.8)] = 1.5
    checker = ((x // 6 + y // 6) % 2).astype(np.float32)
    albedo = np.stack([0.35 + 0.4 * checker, 0.3 + 0.35 * checker, 0.25 + 0.3 * checker], -1)
    beta = np.array([0.60, 0.12, 0.09], np.float32)
    back = np.array([0.05, 0.45, 0.55], np.float32)
    t = np.exp(-beta * z[..., None])
    img = np.clip(albedo * t + back * (1 - t), 0, 1)
    return (img * 255).round().astype(np.uint8)


def jpeg(arr, quality=90):
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, "JPEG", quality=quality)
    return buf.getvalue()


def start_server(binary, workers):
    proc = subprocess.Popen(
        [binary, "serve", "--addr", "127.0.0.1:0", "--workers", str(workers)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    addr = None
    for line in proc.stderr:
        if line.startswith("listening on "):
            addr = line.split()[-1]
            break
    if addr is None:
        raise SystemExit("the server did not start")
    threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()
    base = f"http://{addr}"
    for _ in range(600):
        try:
            with urllib.request.urlopen(base + "/readyz") as r:
                if r.status == 200:
                    break
        except Exception:
            time.sleep(0.05)
    return proc, addr


def closed_loop(url, frame, n):
    """Round-trip times (s) of n frames sent one at a time."""
    times = []
    with connect(url, max_size=None) as ws:
        for _ in range(n):
            t = time.perf_counter()
            ws.send(frame)
            meta = json.loads(ws.recv())
            assert "status" not in meta, meta
            ws.recv()
            times.append(time.perf_counter() - t)
    return times


def open_loop(url, frame, fps, seconds):
    """Offer frames at `fps` (0 = back to back) for `seconds`; returns per-answer latencies (s),
    frames sent, answered, dropped."""
    sent_at = {}
    latencies = []
    answered = dropped = 0
    with connect(url, max_size=None) as ws:
        stop = threading.Event()
        count = [0]

        def sender():
            period = 1.0 / fps if fps > 0 else 0.0
            start = time.perf_counter()
            i = 0
            while time.perf_counter() - start < seconds:
                if period:
                    target = start + i * period
                    delay = target - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                sent_at[i] = time.perf_counter()
                ws.send(frame)
                i += 1
            count[0] = i
            stop.set()

        th = threading.Thread(target=sender)
        th.start()
        while True:
            meta = json.loads(ws.recv())
            now = time.perf_counter()
            if "status" in meta:
                raise SystemExit(f"frame failed: {meta}")
            ws.recv()
            answered += 1
            dropped += meta["dropped"]
            latencies.append(now - sent_at[meta["frame"]])
            if stop.is_set() and meta["frame"] == count[0] - 1:
                break
        th.join()
    return latencies, count[0], answered, dropped


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def page_weight(base):
    out = {}
    total = 0
    t = time.perf_counter()
    for path in ["/", "/console/console.js", "/console/console.css"]:
        with urllib.request.urlopen(base + path) as r:
            body = r.read()
        out[path] = len(body)
        total += len(body)
    out["total_bytes"] = total
    out["fetch_all_ms"] = (time.perf_counter() - t) * 1e3
    return out


def webdriver(driver, method, path, body=None):
    req = urllib.request.Request(driver + path, method=method,
                                 data=None if body is None else json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req) as r:
        return json.loads(r.read())["value"]


def browser_load(base, runs):
    chromedriver = shutil.which("chromedriver")
    chromium = shutil.which("chromium")
    if not (chromedriver and chromium):
        return {"browser": "chromium/chromedriver not installed"}
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([chromedriver, f"--port={port}"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    driver = f"http://127.0.0.1:{port}"
    profile = tempfile.mkdtemp(prefix="aquadepth-bench-profile-")
    try:
        for _ in range(100):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.05)
        caps = {"capabilities": {"alwaysMatch": {"goog:chromeOptions": {"binary": chromium, "args": [
            "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--no-first-run", f"--user-data-dir={profile}"]}}}}
        session = webdriver(driver, "POST", "/session", caps)["sessionId"]
        loads = []
        for _ in range(runs):
            webdriver(driver, "POST", f"/session/{session}/url", {"url": base + "/"})
            t = webdriver(driver, "POST", f"/session/{session}/execute/sync", {
                "script": "const n = performance.getEntriesByType('navigation')[0];"
                          "return [n.domContentLoadedEventEnd, n.loadEventEnd, n.transferSize];",
                "args": []})
            loads.append(t)
        webdriver(driver, "DELETE", f"/session/{session}")
        return {"browser_runs": runs,
                "dom_content_loaded_ms_median": statistics.median(x[0] for x in loads),
                "load_ms_median": statistics.median(x[1] for x in loads),
                "load_ms_max": max(x[1] for x in loads)}
    finally:
        proc.kill()
        proc.wait()
        shutil.rmtree(profile, ignore_errors=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--binary", default="target/release/aquadepth")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--query", default="", help="extra /stream query, e.g. 'enhance=none'")
    ap.add_argument("--rates", default="2,5,10,20,40,80,0")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--baseline-frames", type=int, default=30)
    ap.add_argument("--browser", action="store_true", help="also time the page in headless Chromium")
    args = ap.parse_args()

    proc, addr = start_server(args.binary, args.workers)
    try:
        frame = jpeg(scene(args.width, args.height))
        query = "model=prior" + (("&" + args.query) if args.query else "")
        url = f"ws://{addr}/stream?{query}"
        closed_loop(url, frame, 5)  # warm-up
        base_times = closed_loop(url, frame, args.baseline_frames)
        service = statistics.median(base_times)
        print(json.dumps({"measure": "single_frame_service", "query": query,
                          "size": [args.width, args.height], "frames": len(base_times),
                          "median_ms": service * 1e3, "p95_ms": pct(base_times, 0.95) * 1e3}))
        for rate in [float(r) for r in args.rates.split(",")]:
            lat, sent, answered, dropped = open_loop(url, frame, rate, args.seconds)
            print(json.dumps({
                "measure": "offered_rate", "fps": rate or "max", "sent": sent,
                "answered": answered, "dropped": dropped,
                "answered_fps": answered / args.seconds,
                "latency_p50_ms": pct(lat, 0.5) * 1e3, "latency_p95_ms": pct(lat, 0.95) * 1e3,
                "latency_max_ms": max(lat) * 1e3,
                "p50_over_service": pct(lat, 0.5) / service,
                "p95_over_service": pct(lat, 0.95) / service,
                "max_over_service": max(lat) / service}))
        print(json.dumps({"measure": "console_page", **page_weight(f"http://{addr}")}))
        if args.browser:
            print(json.dumps({"measure": "console_browser_load", **browser_load(f"http://{addr}", 5)}))
    finally:
        proc.terminate()
        proc.wait()


if __name__ == "__main__":
    sys.exit(main())
