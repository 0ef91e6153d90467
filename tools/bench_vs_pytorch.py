#!/usr/bin/env python3
"""Served UDepth speed as a ratio against the authors' PyTorch eager forward, in one run.

    python tools/bench_vs_pytorch.py --checkpoint CK.pth --model DIR [--model DIR2 ...] \
        --image FRAME [--aquadepth target/release/aquadepth] [--authors-code UDEPTH_CLONE] \
        [--threads 2] [--rounds 3] [--frames 6]

Each round runs, one after the other, ``aquadepth bench depth FRAME --model DIR --enhance none
--refine none --size model --intra-threads T --frames N`` for every --model, then N timed
forwards of the PyTorch network at T threads (torch.set_num_threads) on the same frame
(resized to 640×480, RMI or RGB as the first model's manifest says), so a busy machine slows
both alike. The report gives per-model medians over all rounds of aquadepth's ``infer_ms``
(the ONNX Runtime run) and ``total_ms`` (decode → encode), the PyTorch forward's median, the
ratios PyTorch / aquadepth, and the effective FLOP rate (37.3 GFLOP per 640×480 frame, the
network's multiply-accumulates × 2) against --peak-gflops.

The PyTorch side: with --authors-code, the authors' own model code from a clone of their
repository (``model/udepth.py``; imported from there, torchvision's MobileNetV2 built with
``weights=None`` so nothing downloads; needs torchvision), loaded with the checkpoint;
without it, this project's re-definition with the authors' operator order
(tools/udepth/model.py, ``head="reference"``). Both run under ``torch.no_grad()`` in eval
mode (the authors' inference script keeps autograd on, which is slower: our baseline is the
stronger one).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
import tomllib

import numpy as np


sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from udepth.inputs import batch_nchw, load_image

GFLOP_PER_FRAME = 37.3


def authors_model(code_dir: str, checkpoint: str):
    """The authors' UDepth class, built without any download, with the checkpoint loaded."""
    import torch
    import torchvision.models as tvm

    plain = tvm.mobilenet_v2
    tvm.mobilenet_v2 = lambda *a, **k: plain(weights=None)  # their Encoder asks for pretrained=True
    sys.path.insert(0, os.path.abspath(code_dir))
    try:
        from model.udepth import UDepth as Theirs

        # (their Encoder looks torchvision's builder up when it is constructed)
        net = Theirs(None, n_bins=80, min_val=0.001, max_val=1, norm="linear")
    finally:
        sys.path.pop(0)
        tvm.mobilenet_v2 = plain
    from udepth.model import _unwrap_state_dict

    net.load_state_dict(_unwrap_state_dict(torch.load(checkpoint, map_location="cpu", weights_only=True)), strict=True)
    return net.eval()


def our_reference(checkpoint: str):
    from udepth import UDepth, load_checkpoint

    return load_checkpoint(UDepth(head="reference"), checkpoint).eval()


def check_deviation(args, net, space: str) -> None:
    """Max |graph − PyTorch forward| of each model's served output (the issue's "checked by")."""
    import onnxruntime as ort
    import torch

    from udepth.inputs import image_files

    frames = image_files(args.dev_dir) if args.dev_dir else [args.image]
    xs = [batch_nchw([load_image(p, 640, 480)], space) for p in frames]
    with torch.no_grad():
        refs = [net(torch.from_numpy(x))[1].numpy() for x in xs]
    for m in args.model:
        man_path = m if m.endswith(".toml") else os.path.join(m, "manifest.toml")
        with open(man_path, "rb") as f:
            man = tomllib.load(f)
        so = ort.SessionOptions()
        so.intra_op_num_threads = args.threads
        sess = ort.InferenceSession(os.path.join(os.path.dirname(man_path), man["file"]), so, providers=["CPUExecutionProvider"])
        devs = [float(np.abs(sess.run([man["output"]], {man["input"]: x})[0] - r).max()) for x, r in zip(xs, refs)]
        print(f"deviation {m} ({man['file']}) vs PyTorch forward: max {max(devs):.3e} over {len(xs)} frames", flush=True)


def run_python_ort(model: str, image: str, threads: int, frames: int) -> dict:
    """The same measurement in Python onnxruntime: a fresh session, one warm-up, median run."""
    import onnxruntime as ort

    man_path = model if model.endswith(".toml") else os.path.join(model, "manifest.toml")
    with open(man_path, "rb") as f:
        man = tomllib.load(f)
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(os.path.join(os.path.dirname(man_path), man["file"]), so, providers=["CPUExecutionProvider"])
    w, h = man["input_size"]
    feed = {man["input"]: batch_nchw([load_image(image, w, h)], man["input_space"])}
    sess.run([man["output"]], feed)
    ts = []
    for _ in range(frames):
        t0 = time.perf_counter()
        sess.run([man["output"]], feed)
        ts.append((time.perf_counter() - t0) * 1e3)
    med = statistics.median(ts)
    return {"infer_ms": med, "total_ms": med}


def run_aquadepth(exe: str, model: str, image: str, threads: int, frames: int) -> dict:
    cmd = [exe, "bench", "depth", image, "--model", model, "--enhance", "none", "--refine", "none"]
    cmd += ["--size", "model", "--intra-threads", str(threads), "--frames", str(frames), "--warmup", "1"]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    line = next(ln for ln in reversed(out.splitlines()) if ln.startswith("{"))
    return json.loads(line)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, help="state dict the exported models were made from")
    ap.add_argument("--model", action="append", required=True, help="exported folder or manifest (repeatable)")
    ap.add_argument("--image", required=True)
    ap.add_argument("--aquadepth", default="target/release/aquadepth")
    ap.add_argument(
        "--python-ort",
        action="store_true",
        help="time the models in Python onnxruntime instead of aquadepth (no Rust build needed; "
        "reported as infer only)",
    )
    ap.add_argument("--authors-code", help="a clone of the authors' repository (uses its model/ package)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=6, help="timed frames per side per round")
    ap.add_argument("--peak-gflops", type=float, default=332.8, help="machine fp32 peak (default: 2 cores × 2.6 GHz × 64)")
    ap.add_argument("--json", help="also write the raw results here")
    ap.add_argument(
        "--dev-dir",
        help="also report each model's max |ONNX Runtime − PyTorch| on these frames (Python onnxruntime, "
        "640×480; default: the bench frame only)",
    )
    args = ap.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    net = authors_model(args.authors_code, args.checkpoint) if args.authors_code else our_reference(args.checkpoint)
    which = "authors' model code" if args.authors_code else "tools/udepth reference order"
    first = args.model[0]
    man_path = first if first.endswith(".toml") else os.path.join(first, "manifest.toml")
    with open(man_path, "rb") as f:
        space = tomllib.load(f)["input_space"]
    x = torch.from_numpy(batch_nchw([load_image(args.image, 640, 480)], space))
    with torch.no_grad():
        net(x)
    check_deviation(args, net, space)
    torch_ms: list[float] = []
    served: dict[str, dict[str, list[float]]] = {m: {"infer_ms": [], "total_ms": []} for m in args.model}
    for r in range(args.rounds):
        for m in args.model:
            if args.python_ort:
                res = run_python_ort(m, args.image, args.threads, args.frames)
            else:
                res = run_aquadepth(args.aquadepth, m, args.image, args.threads, args.frames)
            served[m]["infer_ms"].append(res["infer_ms"])
            served[m]["total_ms"].append(res["total_ms"])
        ts = []
        with torch.no_grad():
            for _ in range(args.frames):
                t0 = time.perf_counter()
                net(x)
                ts.append((time.perf_counter() - t0) * 1e3)
        torch_ms.append(statistics.median(ts))
        print(
            f"round {r + 1}: PyTorch {torch_ms[-1]:.1f} ms; "
            + "; ".join(f"{os.path.basename(m.rstrip('/'))} infer {served[m]['infer_ms'][-1]:.1f} total {served[m]['total_ms'][-1]:.1f}" for m in args.model),
            flush=True,
        )
    pt = statistics.median(torch_ms)
    print(f"\n{args.threads} threads, {args.rounds} rounds × {args.frames} frames, image {args.image}; PyTorch = {which}, torch {torch.__version__}")
    print(f"{'side':32s} {'median ms':>10s} {'PyTorch/this':>13s} {'GFLOP/s':>8s} {'of peak':>8s}")
    print(f"{'PyTorch eager forward':32s} {pt:10.1f} {1.0:13.2f} {GFLOP_PER_FRAME / pt * 1e3:8.1f} {GFLOP_PER_FRAME / pt * 1e3 / args.peak_gflops:8.1%}")
    rows = {"pytorch_ms": torch_ms, "served": served, "threads": args.threads, "baseline": which}
    for m in args.model:
        for key in ("infer_ms", "total_ms"):
            v = statistics.median(served[m][key])
            label = f"{os.path.basename(m.rstrip('/'))} {key[:-3]}"
            print(f"{label:32s} {v:10.1f} {pt / v:13.2f} {GFLOP_PER_FRAME / v * 1e3:8.1f} {GFLOP_PER_FRAME / v * 1e3 / args.peak_gflops:8.1%}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
