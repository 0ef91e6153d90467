#!/usr/bin/env python3
"""GPU check for an exported UDepth folder: CUDA execution provider vs CPU, FPS vs PyTorch, short training.

    python tools/gpu_check.py --model DIR --checkpoint CK.pth [--image FRAME] \
        [--train-images RGB_DIR --train-gt DEPTH_DIR] [--runs 50]

Needs ``onnxruntime-gpu`` and a CUDA build of PyTorch (``tools/gpu_check.sh`` installs them
into a virtual environment first). It prints, on one frame at 640×480:

1. the max |CUDA − CPU| of the served ``depth`` output of DIR's fp32 graph (manifest.fp32.toml
   when present, else manifest.toml);
2. frames per second of that graph on the CUDA execution provider (batch 1, --runs runs after
   a warm-up) against the PyTorch network in the authors' operator order on the same GPU
   (``torch.no_grad()``, eval, fp32; torch.cuda.synchronize around each run). The UDepth paper
   reports 66 FPS on its GPU; the ratio is the comparable figure;
3. with --train-images/--train-gt, a 2-epoch training run on CUDA (tools/train_udepth.py),
   whose per-epoch losses are printed.

The service itself needs none of this: without a GPU it keeps serving on the CPU provider.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
import tomllib

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from udepth.inputs import batch_nchw, load_image, synthetic_scene


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="folder written by export_udepth.py")
    ap.add_argument("--checkpoint", required=True, help="the state dict it was exported from")
    ap.add_argument("--image", help="a frame (default: a synthetic scene)")
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--train-images")
    ap.add_argument("--train-gt")
    args = ap.parse_args()

    import onnxruntime as ort
    import torch

    from udepth import UDepth, load_checkpoint

    print(f"onnxruntime {ort.__version__} providers {ort.get_available_providers()}; torch {torch.__version__}, cuda {torch.cuda.is_available()}")
    if "CUDAExecutionProvider" not in ort.get_available_providers() or not torch.cuda.is_available():
        print("no CUDA execution provider or no CUDA PyTorch: nothing to measure", file=sys.stderr)
        return 2
    man_file = next(p for p in ("manifest.fp32.toml", "manifest.toml") if os.path.exists(os.path.join(args.model, p)))
    with open(os.path.join(args.model, man_file), "rb") as f:
        man = tomllib.load(f)
    path = os.path.join(args.model, man["file"])
    w, h = man["input_size"]
    frame = load_image(args.image, w, h) if args.image else synthetic_scene(np.random.default_rng(7), w, h)
    x = batch_nchw([frame], man["input_space"])
    feed = {man["input"]: x}

    cpu = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    gpu = ort.InferenceSession(path, providers=["CUDAExecutionProvider", "CPUExecutionProvider"])
    print(f"session providers: {gpu.get_providers()}")
    ref = cpu.run([man["output"]], feed)[0]
    out = gpu.run([man["output"]], feed)[0]
    print(f"1. {man_file} ({man['file']}): max |CUDA - CPU| = {float(np.abs(out - ref).max()):.3e}")

    for _ in range(5):
        gpu.run([man["output"]], feed)
    ts = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        gpu.run([man["output"]], feed)
        ts.append(time.perf_counter() - t0)
    ort_s = statistics.median(ts)

    net = load_checkpoint(UDepth(head="reference"), args.checkpoint).eval().cuda()
    xt = torch.from_numpy(x).cuda()
    ts = []
    with torch.no_grad():
        for _ in range(5):
            net(xt)
        torch.cuda.synchronize()
        for _ in range(args.runs):
            t0 = time.perf_counter()
            net(xt)
            torch.cuda.synchronize()
            ts.append(time.perf_counter() - t0)
        dev = float((net(xt)[1].cpu() - torch.from_numpy(ref)).abs().max())
    pt_s = statistics.median(ts)
    print(
        f"2. {torch.cuda.get_device_name()}: ONNX Runtime CUDA {ort_s * 1e3:.2f} ms ({1 / ort_s:.1f} FPS), "
        f"PyTorch eager {pt_s * 1e3:.2f} ms ({1 / pt_s:.1f} FPS), ratio {pt_s / ort_s:.2f}; "
        f"PyTorch CUDA vs ORT CPU max dev {dev:.3e} (paper: 66 FPS)"
    )
    if args.train_images and args.train_gt:
        out_dir = os.path.join(os.environ.get("OUT", "/tmp"), "gpu-train")
        cmd = [sys.executable, os.path.join(HERE, "train_udepth.py"), "--images", args.train_images, "--gt", args.train_gt]
        cmd += ["--out", out_dir, "--epochs", "2", "--device", "cuda", "--size", "640x480", "--batch-size", "4"]
        print("3. " + " ".join(cmd[1:]), flush=True)
        t0 = time.time()
        rc = subprocess.run(cmd).returncode
        print(f"   training exited {rc} after {time.time() - t0:.0f}s")
        return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
