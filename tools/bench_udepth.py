#!/usr/bin/env python3
"""Time exported UDepth variants side by side in Python ONNX Runtime (the raw baseline).

    python tools/bench_udepth.py DIR_A DIR_B ... [--image IMG] [--threads 1,2] [--rounds 5]

Every model folder (with manifest.toml + model.onnx, or a bare .onnx) gets one session per
thread count. The rounds interleave the models (A, B, C, A, B, C, ...) so a noisy, shared
machine slows them alike; each round runs --iters timed inferences after a warm-up, and the
report gives the median latency, FPS, the ratio to the first model, and each model's max
deviation from the first one's output on the same input (its [0, 1] depth map; a map of
another size is first resized bilinearly to the first one's size).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import tomllib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from udepth.inputs import batch_nchw, load_image, synthetic_scene


def resolve(path: str) -> tuple[str, dict]:
    """A folder (its manifest.toml), a manifest file (e.g. manifest.fp32.toml) or a bare .onnx."""
    manifest = os.path.join(path, "manifest.toml") if os.path.isdir(path) else path
    if manifest.endswith(".toml"):
        with open(manifest, "rb") as f:
            man = tomllib.load(f)
        return os.path.join(os.path.dirname(manifest), man["file"]), man
    return path, {
        "name": os.path.basename(path),
        "input": "image",
        "output": "depth",
        "input_space": "rmi",
        "input_size": [640, 480],
    }


def resize_bilinear(img: np.ndarray, h: int, w: int) -> np.ndarray:
    """[N, 1, h0, w0] → [N, 1, h, w], bilinear at half-pixel centres (edge-clamped)."""
    h0, w0 = img.shape[2:]
    ys = np.clip((np.arange(h) + 0.5) * h0 / h - 0.5, 0, h0 - 1)
    xs = np.clip((np.arange(w) + 0.5) * w0 / w - 0.5, 0, w0 - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, h0 - 1), np.minimum(x0 + 1, w0 - 1)
    fy, fx = (ys - y0)[:, None], (xs - x0)[None, :]
    a, b = img[..., y0[:, None], x0[None, :]], img[..., y0[:, None], x1[None, :]]
    c, d = img[..., y1[:, None], x0[None, :]], img[..., y1[:, None], x1[None, :]]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def profile(ort, path: str, man: dict, frame: np.ndarray, threads: int, level, runs: int) -> None:
    import collections
    import tempfile

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.graph_optimization_level = level
    so.enable_profiling = True
    so.profile_file_prefix = os.path.join(tempfile.gettempdir(), "bench_udepth_profile")
    sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    feed = {man["input"]: batch_nchw([frame], man["input_space"])}
    sess.run([man["output"]], feed)  # warm-up: also profiled, then dropped below
    sess.run([man["output"]], feed)
    for _ in range(runs):
        sess.run([man["output"]], feed)
    trace = sess.end_profiling()
    with open(trace) as f:
        events = json.load(f)
    os.remove(trace)
    # keep the last `runs` model runs only
    starts = [e["ts"] for e in events if e.get("cat") == "Session" and e["name"] == "model_run"]
    t0 = sorted(starts)[-runs] if len(starts) >= runs else 0
    by_op: collections.Counter = collections.Counter()
    by_node: collections.Counter = collections.Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time") and e["ts"] >= t0:
            by_op[e["args"]["op_name"]] += e["dur"]
            by_node[e["name"][: -len("_kernel_time")]] += e["dur"]
    total = sum(by_op.values()) or 1
    print(f"\n{path}: {total / runs / 1e3:.1f} ms of kernel time per run ({threads} threads, {runs} runs)")
    for op, t in by_op.most_common(10):
        print(f"  {op:28s} {100 * t / total:5.1f}%")
    print("  -- nodes")
    for node, t in by_node.most_common(10):
        print(f"  {node[:70]:70s} {100 * t / total:5.1f}%")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "models", nargs="+", help="exported folders, manifest .toml files or bare .onnx files; the first is the baseline"
    )
    ap.add_argument("--image", help="an image (resized to each model's input size); default: a synthetic scene")
    ap.add_argument("--threads", default="2", help="comma list of intra-op thread counts")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--iters", type=int, default=4, help="timed runs per model per round")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument(
        "--opt-level", choices=("basic", "extended", "all"), default="all", help="ORT graph optimisation level"
    )
    ap.add_argument("--json", help="also write the results here")
    ap.add_argument(
        "--profile",
        action="store_true",
        help="instead of timing, run ONNX Runtime's profiler (first thread count) and print "
        "each model's share of kernel time by operator type and by node",
    )
    args = ap.parse_args()

    import onnxruntime as ort

    level = {
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    }[args.opt_level]
    threads = [int(t) for t in args.threads.split(",")]
    models = [resolve(p) for p in args.models]

    frames: dict[tuple[int, int], np.ndarray] = {}
    for _, man in models:
        size = tuple(man["input_size"])
        if size not in frames:
            w, h = size
            frames[size] = (
                load_image(args.image, w, h) if args.image else synthetic_scene(np.random.default_rng(7), w, h)
            )

    print(
        f"onnxruntime {ort.__version__}, opt level {args.opt_level}, cpus {os.cpu_count()}, "
        f"input {'synthetic scene' if not args.image else args.image}"
    )
    if args.profile:
        for path, man in models:
            profile(ort, path, man, frames[tuple(man["input_size"])], threads[0], level, args.iters)
        return 0

    results = []
    for nt in threads:
        sessions = []
        for path, man in models:
            so = ort.SessionOptions()
            so.intra_op_num_threads = nt
            so.inter_op_num_threads = 1
            so.graph_optimization_level = level
            sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
            x = batch_nchw([frames[tuple(man["input_size"])]], man["input_space"])
            feed = {man["input"]: x}
            for _ in range(args.warmup):
                out = sess.run([man["output"]], feed)[0]
            sessions.append((sess, man, feed, out))
        times: list[list[float]] = [[] for _ in sessions]
        for _ in range(args.rounds):
            for i, (sess, man, feed, _out) in enumerate(sessions):
                for _ in range(args.iters):
                    t0 = time.perf_counter()
                    sess.run([man["output"]], feed)
                    times[i].append(time.perf_counter() - t0)
        base_out = sessions[0][3]
        base_med = statistics.median(times[0])
        print(f"\nintra-op threads = {nt}   ({args.rounds} rounds x {args.iters} runs, interleaved)")
        print(f"{'model':40s} {'median ms':>10s} {'FPS':>7s} {'speed-up':>8s} {'max dev':>9s}")
        for (path, man), (_s, _m, _f, out), ts in zip(models, sessions, times):
            med = statistics.median(ts)
            # a reduced-size variant is compared after resizing its map to the baseline's size
            cmp = out if out.shape == base_out.shape else resize_bilinear(out, *base_out.shape[2:])
            dev = float(np.abs(cmp - base_out).max())
            label = os.path.basename(os.path.dirname(path)) or man["name"]
            print(f"{label:40s} {med * 1e3:10.1f} {1 / med:7.2f} {base_med / med:8.2f} {dev:9.2e}")
            results.append(
                {
                    "model": label,
                    "threads": nt,
                    "median_s": med,
                    "fps": 1 / med,
                    "speedup": base_med / med,
                    "max_dev_vs_first": dev,
                    "samples": ts,
                }
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
