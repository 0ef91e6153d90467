#!/usr/bin/env python3
"""Independent numpy + OpenCV implementation of aquadepth's enhancement pipeline (SPEC §1).

It is written straight from the SPEC table, pixel arrays in, pixel arrays out, sharing no code
or tricks with the Rust implementation, and is used for two manual checks (never from the
test suite):

  psnr   IMAGE... --binary target/release/aquadepth
         decode each image once (OpenCV), save it as PNG, run `aquadepth enhance` on that PNG
         for every method, and print the PSNR (dB) of aquadepth's output against this
         reference, as a Markdown table.
  bench  IMAGE [--frames N] [--method M] [--threads T]
         time this implementation per frame (median ms, one JSON line): the speed baseline.
  enhance IN OUT [--method M] [--sigma S] [--alpha A] [--no-compensate-blue]

Run it from a virtual environment outside the repository with numpy and
opencv-python-headless installed.
"""

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np

METHODS = ["none", "compensate", "whitebalance", "ghe", "unsharp", "fusion"]


def step1(rgb, compensate_blue=True):
    """Red/blue compensation on [0, 1] floats."""
    i = rgb.astype(np.float32) / np.float32(255.0)
    r, g, b = i[..., 0], i[..., 1], i[..., 2]
    mr, mg, mb = (float(c.mean(dtype=np.float64)) for c in (r, g, b))
    r1 = np.clip(r + np.float32(mg - mr) * (1 - r) * g, 0, 1)
    b1 = np.clip(b + np.float32(mg - mb) * (1 - b) * g, 0, 1) if compensate_blue else b
    return np.stack([r1, g, b1], axis=-1)


def step2(s1, alpha=0.005):
    """Gray-World-guided simplest colour balance, rounded to 8 bits."""
    x = s1 * np.float32(255.0)
    avg = x.reshape(-1, 3).mean(axis=0, dtype=np.float64)
    ratios = np.where(avg > 0, avg.max() / np.maximum(avg, 1e-300), np.inf) if avg.max() > 0 else np.ones(3)
    out = np.empty_like(x)
    for c in range(3):
        q1 = min(alpha * ratios[c], 0.5)
        q2 = 1.0 - q1
        lo, hi = np.quantile(x[..., c], [q1, q2])
        ch = x[..., c]
        if hi > lo:
            out[..., c] = (np.clip(ch, lo, hi) - lo) / (hi - lo) * 255.0
        else:
            out[..., c] = ch
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def ghe(img):
    """Equalise V = max(R, G, B) with the classic LUT; scale each channel by V'/V."""
    v = img.max(axis=-1)
    hist = np.bincount(v.ravel(), minlength=256).astype(np.int64)
    n = v.size
    i0 = int(np.flatnonzero(hist)[0])
    if n == hist[i0]:
        lut = np.arange(256, dtype=np.float64)
    else:
        cdf = np.cumsum(hist)
        lut = np.round(255.0 * (cdf - hist[i0]) / (n - hist[i0]))
        lut[:i0] = 0
    vn = lut[v]
    scale = np.where(v > 0, vn / np.maximum(v, 1), 0.0)
    return np.clip(np.round(img * scale[..., None]), 0, 255).astype(np.uint8)


def unsharp(img, sigma=2.0):
    """2·I − G_σ * I with OpenCV's Gaussian, radius ceil(4σ), reflect-101 borders."""
    if sigma == 0:
        return img.copy()
    k = 2 * math.ceil(4 * sigma) + 1
    f = img.astype(np.float32)
    blur = cv2.GaussianBlur(f, (k, k), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT_101)
    return np.clip(np.round(2 * f - blur), 0, 255).astype(np.uint8)


def enhance(rgb, method="fusion", sigma=2.0, alpha=0.005, compensate_blue=True):
    if method == "none":
        return rgb.copy()
    s1 = step1(rgb, compensate_blue)
    if method == "compensate":
        return np.clip(np.round(s1 * 255.0), 0, 255).astype(np.uint8)
    s2 = step2(s1, alpha)
    if method == "whitebalance":
        return s2
    if method == "ghe":
        return ghe(s2)
    if method == "unsharp":
        return unsharp(s2, sigma)
    a = ghe(s2).astype(np.uint16)
    b = unsharp(s2, sigma).astype(np.uint16)
    return ((a + b + 1) // 2).astype(np.uint8)


def read_rgb(path):
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        sys.exit(f"cannot read {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def write_rgb(path, rgb):
    cv2.imwrite(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * math.log10(255.0**2 / mse)


def cmd_psnr(args):
    print("| image | size | " + " | ".join(METHODS) + " |")
    print("|---|---|" + "---|" * len(METHODS))
    worst = {m: float("inf") for m in METHODS}
    with tempfile.TemporaryDirectory() as tmp:
        for path in args.images:
            rgb = read_rgb(path)
            src = os.path.join(tmp, "in.png")
            write_rgb(src, rgb)
            row = []
            for m in METHODS:
                out = os.path.join(tmp, f"{m}.png")
                subprocess.run([args.binary, "enhance", src, "-o", out, "--method", m], check=True)
                got = read_rgb(out)
                p = psnr(got, enhance(rgb, m))
                worst[m] = min(worst[m], p)
                row.append("identical" if p == float("inf") else f"{p:.1f}")
            h, w = rgb.shape[:2]
            print(f"| {os.path.basename(path)} | {w}×{h} | " + " | ".join(row) + " |")
    print("| **minimum** | | " + " | ".join("identical" if worst[m] == float("inf") else f"**{worst[m]:.1f}**" for m in METHODS) + " |")


def cmd_bench(args):
    cv2.setNumThreads(args.threads)
    rgb = read_rgb(args.image)
    enhance(rgb, args.method)  # warm-up
    times, cpu = [], []
    for _ in range(args.frames):
        t, c = time.perf_counter(), time.thread_time()
        enhance(rgb, args.method)
        times.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.thread_time() - c) * 1e3)
    h, w = rgb.shape[:2]
    print(json.dumps({"impl": "numpy+opencv", "width": w, "height": h, "frames": args.frames,
                      "threads": args.threads, "method": args.method,
                      "enhance_ms": statistics.median(times),
                      "enhance_cpu_ms": statistics.median(cpu) if args.threads == 1 else None,
                      "numpy": np.__version__, "opencv": cv2.__version__}))


def cmd_enhance(args):
    out = enhance(read_rgb(args.input), args.method, args.sigma, args.alpha, not args.no_compensate_blue)
    write_rgb(args.output, out)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("psnr")
    a.add_argument("images", nargs="+")
    a.add_argument("--binary", required=True)
    a.set_defaults(fn=cmd_psnr)
    b = sub.add_parser("bench")
    b.add_argument("image")
    b.add_argument("--frames", type=int, default=20)
    b.add_argument("--method", default="fusion", choices=METHODS)
    b.add_argument("--threads", type=int, default=1)
    b.set_defaults(fn=cmd_bench)
    e = sub.add_parser("enhance")
    e.add_argument("input")
    e.add_argument("output")
    e.add_argument("--method", default="fusion", choices=METHODS)
    e.add_argument("--sigma", type=float, default=2.0)
    e.add_argument("--alpha", type=float, default=0.005)
    e.add_argument("--no-compensate-blue", action="store_true")
    e.set_defaults(fn=cmd_enhance)
    args = p.parse_args()
    args.fn(args)


if __name__ == "__main__":
    main()
