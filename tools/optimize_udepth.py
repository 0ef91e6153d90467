#!/usr/bin/env python3
"""Make a serving variant of an exported UDepth folder: INT8 QDQ (static, calibrated).

    python tools/optimize_udepth.py --src DIR_FP32 --out DIR_INT8 [--calib-dir IMAGES]

The source is a folder written by tools/export_udepth.py (use the default fused head: the
bin softmax then stays on the last axis and is kept in fp32). Calibration runs on synthetic
underwater frames (always) plus, optionally, a folder of real images; every frame is used
both as is and contrast-stretched, since the service feeds the network enhanced frames by
default. Weights are int8 per output channel, activations uint8 (the u8s8 form ONNX Runtime's
VNNI/AMX kernels run). The result is compared with the source graph on held-out frames
(synthetic, plus --eval-dir if given) and the export fails when the max deviation on the
[0, 1] depth output exceeds --max-dev (default 0.01).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
import tomllib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from udepth.inputs import batch_nchw, image_files, load_image, synthetic_scene
from udepth.manifest import write_manifest

# Node-name prefixes of the TorchScript export (module paths), grouped for --keep-fp32.
GROUPS = {
    # top-level ops: bin edges/centres, the fused logits MatMul, softmax, weighted sum
    "head": lambda n: not n.startswith(("/encoder/", "/decoder/", "/adaptive_bins_layer/")),
    # the patch transformer and bin-width regressor (tiny, and they set every bin centre)
    "transformer": lambda n: (
        n.startswith(("/adaptive_bins_layer/patch_transformer/", "/adaptive_bins_layer/regressor/"))
        or (n.startswith("/adaptive_bins_layer/") and "conv3x3" not in n)
    ),
    "mvit-conv": lambda n: n.startswith("/adaptive_bins_layer/conv3x3/"),
    "decoder-last": lambda n: n.startswith("/decoder/up5/"),
    "stem": lambda n: n.startswith("/encoder/original_model/features/features.0/"),
    "encoder": lambda n: n.startswith("/encoder/"),
    "decoder": lambda n: n.startswith("/decoder/"),
}


def group_matcher(item: str):
    """A named group, or any node-name prefix starting with '/' (e.g. /decoder/up4/)."""
    if item.startswith("/"):
        return lambda n: n.startswith(item)
    return GROUPS[item]


def stretch(frame: np.ndarray) -> np.ndarray:
    """Per-channel 0.5–99.5 % stretch: a stand-in for the service's enhancement output."""
    lo = np.percentile(frame, 0.5, axis=(0, 1), keepdims=True)
    hi = np.percentile(frame, 99.5, axis=(0, 1), keepdims=True)
    return np.clip((frame - lo) / np.maximum(hi - lo, 1e-3), 0, 1).astype(np.float32)


def frames_from(folder: str | None, n_synth: int, seed: int, w: int, h: int, limit: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = [synthetic_scene(rng, w, h) for _ in range(n_synth)]
    if folder:
        out += [load_image(p, w, h) for p in image_files(folder)[:limit]]
    return out


class Reader:
    """onnxruntime.quantization CalibrationDataReader over prepared frames (batch 1)."""

    def __init__(self, name: str, frames: list[np.ndarray], space: str):
        self.items = iter([{name: batch_nchw([f], space)} for f in frames])

    def get_next(self):
        return next(self.items, None)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", required=True, help="fp32 folder from export_udepth.py")
    ap.add_argument("--out", required=True)
    ap.add_argument("--name", help="manifest name (default: <source name>-int8)")
    ap.add_argument("--calib-dir", help="folder of real images for calibration (read at export time only)")
    ap.add_argument("--calib-synthetic", type=int, default=8, help="synthetic calibration frames")
    ap.add_argument("--calib-limit", type=int, default=16, help="max images taken from --calib-dir")
    ap.add_argument("--calib-method", choices=("minmax", "percentile", "entropy"), default="minmax")
    ap.add_argument(
        "--keep-fp32",
        default="head,transformer",
        help=f"comma list of node groups left in fp32 ({', '.join(GROUPS)}; 'none')",
    )
    ap.add_argument("--eval-dir", help="folder of real images for the deviation check")
    ap.add_argument("--eval-synthetic", type=int, default=4)
    ap.add_argument("--max-dev", type=float, default=0.01, help="fail above this max |int8 - fp32|")
    args = ap.parse_args()

    import onnx
    import onnxruntime as ort
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with open(os.path.join(args.src, "manifest.toml"), "rb") as f:
        man = tomllib.load(f)
    src_model = os.path.join(args.src, man["file"])
    w, h = man["input_size"]
    space = man["input_space"]
    groups = [g for g in args.keep_fp32.split(",") if g and g != "none"]
    for g in groups:
        if g not in GROUPS and not g.startswith("/"):
            ap.error(f"unknown group {g!r}")
    matchers = [group_matcher(g) for g in groups]

    os.makedirs(args.out, exist_ok=True)
    out_model = os.path.join(args.out, "model.onnx")
    with tempfile.TemporaryDirectory() as tmp:
        pre = os.path.join(tmp, "pre.onnx")
        quant_pre_process(src_model, pre, skip_symbolic_shape=True)
        names = [n.name for n in onnx.load(pre, load_external_data=False).graph.node]
        exclude = [n for n in names if any(m(n) for m in matchers)]
        calib = frames_from(args.calib_dir, args.calib_synthetic, 1001, w, h, args.calib_limit)
        calib += [stretch(f) for f in calib]
        print(
            f"calibrating on {len(calib)} frames ({args.calib_method}); {len(exclude)} nodes kept fp32 "
            f"({', '.join(groups) or 'none'})"
        )
        t0 = time.time()
        quantize_static(
            pre,
            out_model,
            Reader(man["input"], calib, space),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            nodes_to_exclude=exclude,
            calibrate_method={
                "minmax": CalibrationMethod.MinMax,
                "percentile": CalibrationMethod.Percentile,
                "entropy": CalibrationMethod.Entropy,
            }[args.calib_method],
            # (CalibMaxIntermediateOutputs is not used: in ORT 1.31 it drops the batches it
            # should merge; MinMax keeps only per-tensor min/max outputs, so memory is small)
            extra_options={"ActivationSymmetric": False, "WeightSymmetric": True},
        )
        print(f"quantised in {time.time() - t0:.0f}s -> {out_model} ({os.path.getsize(out_model) / 1e6:.1f} MB)")

    # deviation on held-out frames (different seed; optional real images), raw and stretched
    held = frames_from(args.eval_dir, args.eval_synthetic, 2002, w, h, 10_000)
    held += [stretch(f) for f in held]
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    ref = ort.InferenceSession(src_model, so, providers=["CPUExecutionProvider"])
    q8 = ort.InferenceSession(out_model, so, providers=["CPUExecutionProvider"])
    devs, means = [], []
    for f in held:
        x = {man["input"]: batch_nchw([f], space)}
        a = ref.run([man["output"]], x)[0]
        b = q8.run([man["output"]], x)[0]
        devs.append(float(np.abs(a - b).max()))
        means.append(float(np.abs(a - b).mean()))
    max_dev = max(devs)
    print(
        f"deviation int8 vs fp32 on {len(held)} held-out frames: max {max_dev:.4f} "
        f"(median of per-frame max {np.median(devs):.4f}), mean abs {np.mean(means):.5f}"
    )

    name = args.name or f"{man['name']}-int8"
    write_manifest(
        args.out,
        name=name,
        space=space,
        input_size=(w, h),
        notes=[
            (
                f"INT8 QDQ of {os.path.abspath(args.src)} by tools/optimize_udepth.py "
                f"(calibration {args.calib_method}, {len(calib)} frames, fp32 kept: {', '.join(groups) or 'none'})"
            ),
            f"max |int8 - fp32| on {len(held)} held-out frames: {max_dev:.4f}; mean {np.mean(means):.5f}",
        ],
    )
    if max_dev > args.max_dev:
        print(f"FAILED: max deviation {max_dev:.4f} > {args.max_dev}", file=sys.stderr)
        shutil.move(os.path.join(args.out, "manifest.toml"), os.path.join(args.out, "manifest.rejected.toml"))
        return 1
    print(f"wrote {os.path.join(args.out, 'manifest.toml')} (name {name})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
