#!/usr/bin/env python3
"""Export UDepth (the authors' PyTorch checkpoint, or stand-in weights) to ONNX + manifest.

    python tools/export_udepth.py --checkpoint model_RMI.pth --variant rmi --out DIR
    python tools/export_udepth.py --random-init 0 --variant rmi --out DIR

Writes DIR/model.onnx (opset 17, dynamic batch; input ``image`` [N, 3, H, W], outputs
``bin_edges`` [N, 81] and ``depth`` [N, 1, H/2, W/2]) and DIR/manifest.toml, which aquadepth
loads with ``--model DIR`` / ``--models PARENT``. Before writing the manifest the ONNX graph is
run in ONNX Runtime and compared with the PyTorch network (the authors' forward order) on
the same inputs; a deviation above --tolerance fails the export. No network access: the
architecture is built locally and nothing is downloaded.

With --int8 auto (the default for 640×480 exports) the verified fp32 graph then goes through
tools/optimize_udepth.py (INT8 QDQ, calibrated on synthetic frames plus any --calib-dir,
gated on held-out frames: max |int8 − fp32| ≤ --int8-max-dev, default 0.01). When the gate
passes, DIR/model.int8.onnx is written and DIR/manifest.toml serves it; when it fails, the
tool says so and DIR/manifest.toml serves the fp32 graph. DIR/manifest.fp32.toml always
describes the fp32 graph (``--models DIR/manifest.fp32.toml`` serves it explicitly).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from udepth import UDepth, count_parameters, load_checkpoint, random_init
from udepth.inputs import batch_nchw, synthetic_scene
from udepth.manifest import write_manifest

INPUT = "image"
OUTPUTS = ("bin_edges", "depth")


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WxH, got {text!r}") from None
    # The mViT cuts the half-resolution map into 16x16 patches: it needs at least 1 + 48 of
    # them (regression token + queries) and has 500 positional encodings.
    patches = (w // 32) * (h // 32)
    if w % 16 or h % 16 or not 49 <= patches <= 500:
        raise argparse.ArgumentTypeError(
            f"size {w}x{h}: sides must be multiples of 16 and (W/32)*(H/32) in 49..500 "
            f"(here {patches}); e.g. 640x480, 448x336, 320x240"
        )
    return w, h


def condition_stand_in(model: UDepth, seed: int, logit_std: float = 3.0) -> None:
    """Make random weights give a non-degenerate map, so deviations mean something.

    Raw random init gives an almost constant depth map (the bin softmax sees tiny logits, so
    every pixel gets the mean bin centre): any optimisation would then look exact. We scale
    the 1x1 bin-logit conv so the logits over synthetic underwater frames have a set spread;
    the map then spans much of [0, 1]. BatchNorm statistics are left at their init values:
    re-estimating them on synthetic frames makes near-dead channels into huge noise
    amplifiers (a random net has no learnt gains to damp them), which no trained net has.
    This is still not a trained model; only the path is proven.
    """
    rng = np.random.default_rng(seed + 1)
    x = torch.from_numpy(batch_nchw([synthetic_scene(rng, 320, 240) for _ in range(2)], "rmi"))
    model.eval()
    captured = {}
    conv = model.conv_out[0]
    hook = conv.register_forward_hook(lambda _m, _i, out: captured.setdefault("logits", out))
    with torch.no_grad():
        model(x)
    hook.remove()
    spread = float(captured["logits"].std())
    with torch.no_grad():
        scale = logit_std / max(spread, 1e-6)
        conv.weight.mul_(scale)
        conv.bias.mul_(scale)


def verification_inputs(space: str, w: int, h: int, seed: int) -> np.ndarray:
    """Two synthetic underwater frames (batch 2, so the dynamic batch is exercised)."""
    rng = np.random.default_rng(seed)
    return batch_nchw([synthetic_scene(rng, w, h) for _ in range(2)], space)


def export_onnx(model: UDepth, path: str, w: int, h: int, opset: int) -> None:
    dummy = torch.zeros(1, 3, h, w)
    torch.onnx.export(
        model,
        (dummy,),
        path,
        dynamo=False,  # the TorchScript exporter gives a plain, self-contained graph
        input_names=[INPUT],
        output_names=list(OUTPUTS),
        dynamic_axes={INPUT: {0: "batch"}, OUTPUTS[0]: {0: "batch"}, OUTPUTS[1]: {0: "batch"}},
        opset_version=opset,
        do_constant_folding=True,
        external_data=False,
    )


def run_ort(path: str, x: np.ndarray, threads: int = 2) -> list[np.ndarray]:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    return sess.run(list(OUTPUTS), {INPUT: x})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="the authors' state dict (model_RMI.pth / model_RGB.pth)")
    src.add_argument("--random-init", type=int, metavar="SEED", help="stand-in weights (proves the path)")
    ap.add_argument("--variant", choices=("rmi", "rgb"), required=True, help="input space the weights were trained on")
    ap.add_argument("--out", required=True, help="output folder (created)")
    ap.add_argument(
        "--head",
        choices=UDepth.HEADS,
        default="fused",
        help="bin head: 'reference' = the authors' op order (softmax over NCHW channels); "
        "'fused' (default) = equal values, softmax on the last axis, one MatMul (faster)",
    )
    ap.add_argument(
        "--input-size",
        type=parse_size,
        default=(640, 480),
        metavar="WxH",
        help="network input size (default 640x480, the UDepth contract); smaller is a labelled speed/quality trade",
    )
    ap.add_argument("--name", help="model name in the manifest (default udepth-<variant>[-WxH])")
    ap.add_argument("--opset", type=int, default=17)
    ap.add_argument("--tolerance", type=float, default=1e-4, help="max |ORT - PyTorch| allowed")
    ap.add_argument(
        "--no-condition", action="store_true", help="with --random-init: keep the raw init (nearly constant output)"
    )
    ap.add_argument(
        "--int8",
        choices=("auto", "off"),
        help="auto: also make the INT8 variant and serve it when it passes its gate, else fp32 "
        "(default for 640x480); off: fp32 only (default for other sizes)",
    )
    ap.add_argument("--int8-max-dev", type=float, default=0.01, help="INT8 gate: max |int8 - fp32| on held-out frames")
    ap.add_argument("--calib-dir", action="append", help="real images for INT8 calibration (repeatable)")
    ap.add_argument("--eval-dir", action="append", help="real images for the INT8 held-out gate (repeatable)")
    args = ap.parse_args(argv)
    if args.opset < 17:
        ap.error("opset must be >= 17")
    if args.name is not None and not re.fullmatch(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}", args.name):
        ap.error("--name: 1-64 letters, digits, '.', '_', '-', not starting with '.' (the engine's rule)")
    if args.name == "prior":
        ap.error("--name: 'prior' is reserved for the native prior")
    w, h = args.input_size

    torch.manual_seed(0)
    model = UDepth(head="reference")
    if args.checkpoint:
        try:
            load_checkpoint(model, args.checkpoint)
        except (OSError, RuntimeError, ValueError) as e:
            # strict loading lists every missing/unexpected/mis-shaped tensor in the message
            print(f"cannot load {args.checkpoint} as a UDepth state dict: {e}", file=sys.stderr)
            return 2
        source = f"checkpoint {os.path.basename(args.checkpoint)}"
    else:
        random_init(model, args.random_init)
        if not args.no_condition:
            condition_stand_in(model, args.random_init)
        source = f"random-init seed {args.random_init} (stand-in, not trained)"
    model.eval()

    total = count_parameters(model)
    unused = sum(p.numel() for p in model.encoder.original_model.classifier.parameters())
    unused += sum(p.numel() for p in model.decoder.conv3.parameters())
    print(
        f"parameters: {total:,} in the state dict, {total - unused:,} used by the forward pass "
        f"(MobileNetV2 classifier and decoder.conv3 are unused)"
    )

    os.makedirs(args.out, exist_ok=True)
    onnx_path = os.path.join(args.out, "model.onnx")
    for stale in ("manifest.toml", "manifest.fp32.toml", "model.int8.onnx"):
        # a manifest must never describe a graph that has not passed verification
        if os.path.exists(os.path.join(args.out, stale)):
            os.remove(os.path.join(args.out, stale))
    exporter = UDepth(head=args.head)
    exporter.load_state_dict(model.state_dict(), strict=True)
    exporter.eval()
    t0 = time.time()
    export_onnx(exporter, onnx_path, w, h, args.opset)
    print(
        f"exported {onnx_path} ({os.path.getsize(onnx_path) / 1e6:.1f} MB, head={args.head}, "
        f"input {w}x{h}, opset {args.opset}) in {time.time() - t0:.1f}s"
    )

    x = verification_inputs(args.variant, w, h, seed=12345)
    with torch.no_grad():
        ref_edges, ref_depth = (t.numpy() for t in model(torch.from_numpy(x)))
    ort_edges, ort_depth = run_ort(onnx_path, x)
    dev_edges = float(np.abs(ort_edges - ref_edges).max())
    dev_depth = float(np.abs(ort_depth - ref_depth).max())
    print(
        f"verification (ONNX Runtime vs PyTorch reference, batch 2): max |d depth| = {dev_depth:.3e}, "
        f"max |d bin_edges| = {dev_edges:.3e}; depth range [{ref_depth.min():.4f}, {ref_depth.max():.4f}], "
        f"std {ref_depth.std():.4f}"
    )
    if not (dev_depth <= args.tolerance and dev_edges <= args.tolerance):
        print(f"FAILED: deviation above {args.tolerance}", file=sys.stderr)
        return 1

    name = args.name or f"udepth-{args.variant}" + ("" if (w, h) == (640, 480) else f"-{w}x{h}")
    write_manifest(
        args.out,
        name=name,
        space=args.variant,
        input_size=(w, h),
        notes=[
            f"exported by tools/export_udepth.py from {source}",
            f"graph: fp32, head={args.head}; ONNX Runtime vs PyTorch max deviation {dev_depth:.2e}",
        ],
    )
    fp32_manifest = os.path.join(args.out, "manifest.fp32.toml")
    shutil.copyfile(os.path.join(args.out, "manifest.toml"), fp32_manifest)
    int8 = args.int8 or ("auto" if (w, h) == (640, 480) else "off")
    if int8 == "auto":
        picked = pick_int8(args, name)
        print(picked)
    print(f"wrote {os.path.join(args.out, 'manifest.toml')} (name {name}) and {fp32_manifest}")
    return 0


def pick_int8(args, name: str) -> str:
    """Run the INT8 tool on the fp32 folder; serve its graph only when it passed the gate."""
    tool = os.path.join(os.path.dirname(os.path.abspath(__file__)), "optimize_udepth.py")
    with tempfile.TemporaryDirectory(dir=args.out, prefix=".int8-") as work:
        cmd = [sys.executable, tool, "--src", args.out, "--out", work, "--name", name, "--max-dev", str(args.int8_max_dev)]
        for d in args.calib_dir or []:
            cmd += ["--calib-dir", d]
        for d in args.eval_dir or []:
            cmd += ["--eval-dir", d]
        print("INT8: " + " ".join(cmd[1:]), flush=True)
        rc = subprocess.run(cmd).returncode
        if rc != 0 or not os.path.exists(os.path.join(work, "manifest.toml")):
            why = "its deviation gate failed" if os.path.exists(os.path.join(work, "manifest.rejected.toml")) else f"the INT8 tool exited {rc}"
            return f"INT8 not served: {why}; manifest.toml serves the fp32 graph (see the INT8 lines above)"
        shutil.move(os.path.join(work, "model.onnx"), os.path.join(args.out, "model.int8.onnx"))
        with open(os.path.join(work, "manifest.toml"), encoding="utf-8") as f:
            text = f.read()
    text = text.replace('file = "model.onnx"', 'file = "model.int8.onnx"')
    text = f"# served variant picked by tools/export_udepth.py --int8 auto: INT8 passed its gate (fp32: manifest.fp32.toml)\n{text}"
    with open(os.path.join(args.out, "manifest.toml"), "w", encoding="utf-8") as f:
        f.write(text)
    return "INT8 passed its gate: manifest.toml serves model.int8.onnx (manifest.fp32.toml serves the fp32 graph)"


if __name__ == "__main__":
    sys.exit(main())
