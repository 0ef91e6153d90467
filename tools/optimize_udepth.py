#!/usr/bin/env python3
"""Make a serving variant of an exported UDepth folder: INT8 QDQ (static, calibrated).

    python tools/optimize_udepth.py --src DIR_FP32 --out DIR_INT8 [--calib-dir IMAGES]...

The source is a folder written by tools/export_udepth.py (use the default fused head: the
bin softmax then stays on the last axis and is kept in fp32). Calibration runs on synthetic
underwater frames (always) plus, optionally, folders of real images; every frame is used
both as is and contrast-stretched, since the service feeds the network enhanced frames by
default. Weights are int8 per output channel, activations uint8 (the u8s8 form ONNX Runtime's
VNNI/AMX kernels run). The result is compared with the source graph on held-out frames
(synthetic, plus --eval-dir if given) and the export fails when the max deviation on the
[0, 1] depth output exceeds --max-dev (default 0.01): manifest.toml is then not written
(manifest.rejected.toml is left instead).

Before quantising, the wider half of each decoder concat [upsampled, skip] is shrunk towards
the other (--equalize-concats, exact in fp32: one uint8 scale reads the whole concat, and the
skip into up5 spans ~6x the upsampled path's range on the trained stand-in);
--self-check checks that rewrite on two small graphs and exits.

Diagnostics (printed, and the deviations recorded in the manifest's comments):

- conditioning (held-out frames): the fp32 graph's own deviation when its input is perturbed
  by uniform noise of ±--noise-floor 8-bit steps (default 0.5, the rounding of an 8-bit
  image). When that alone exceeds --max-dev the network is ill-conditioned: int8 rounding of
  the blocks near its input or output will exceed it too (the stand-in weights of
  export_udepth.py --random-init are such a network);
- --sensitivity (calibration frames): each block (MobileNetV2 features.0..18, decoder
  conv2/up0..up5, mViT conv) quantised alone, the rest fp32, sorted by the deviation it
  causes, with its share of the conv MACs: the candidates for --keep-fp32;
- 'auto' in --keep-fp32 (default): when the calibration frames' max deviation is above
  --auto-target × --max-dev, the scan runs and blocks are moved to fp32 until it is below
  (or the fp32 share of conv MACs would pass --auto-max-fp32), in the order of
  --auto-order: by default the deviation a block causes alone per share of the conv MACs it
  costs in fp32, so the cheap sensitive encoder blocks go before an expensive decoder block,
  and once the target is met the blocks added on the way are tried back in int8 (on the
  trained stand-in: 42 % of the MACs in fp32 instead of 61 % by deviation alone);
  with --auto-refine a second pass then tries each conv of those blocks back in int8,
  largest first, and keeps it there when the target still holds. The held-out gate then
  decides as always;
- --bench ROUNDS: the source and the result timed interleaved, 2 and 1 intra-op threads.

Accuracy options: --keep-fp32 (node groups or name prefixes left in fp32; default
head,transformer,stem,auto: the fast set, widened by 'auto' only when it misses the target), --calib-method minmax|percentile|entropy, --bias-correction (fold
each conv's int8 weight-rounding bias into its fp32 bias before quantising), --activations
u16 (16-bit activations: ONNX Runtime's CPU provider has no 16-bit conv kernels, so they run
as fp32 with extra Q/DQ — slower than the fp32 graph). docs/models.md §8 has the measurements.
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
from udepth.ptq import (
    blocked_layout_hints,
    blocks,
    channel_means,
    conv_macs,
    correct_weight_rounding_bias,
    decoder_concats,
    equalize_decoder_concats,
    input_noise_deviation,
    split_decoder_concats,
    tensor_ranges,
)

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
    # the two last decoder blocks (120×160 and 240×320: ≈ 8.9 of the ≈ 18.5 G MAC per frame)
    "decoder-late": lambda n: n.startswith(("/decoder/up4/", "/decoder/up5/")),
    # MobileNetV2 features.0–3 (stem and the first two resolutions; cheap)
    "encoder-early": lambda n: n.startswith(tuple(f"/encoder/features.{i}/" for i in range(4))),
    # MobileNetV2's first conv (3→32, stride 2): it reads the network input, whose uint8
    # rounding alone moves the stand-in's output by several hundredths; cheap in fp32
    "stem": lambda n: n.startswith("/encoder/features.0/"),
    "encoder": lambda n: n.startswith("/encoder/"),
    "decoder": lambda n: n.startswith("/decoder/"),
}


# --auto-order cost: a block's priority is max deviation / (fp32 share of conv MACs + this)
AUTO_COST_FLOOR = 0.02
# … and the blocks it added on the way, of at least this share, are then tried back in int8
AUTO_PRUNE_MIN = 0.005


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


def frames_from(folders: list[str] | None, n_synth: int, seed: int, w: int, h: int, limit: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = [synthetic_scene(rng, w, h) for _ in range(n_synth)]
    for folder in folders or []:
        out += [load_image(p, w, h) for p in image_files(folder)[:limit]]
    return out


class Reader:
    """onnxruntime.quantization CalibrationDataReader over prepared frames (batch 1)."""

    def __init__(self, name: str, frames: list[np.ndarray], space: str):
        self.items = ({name: batch_nchw([f], space)} for f in frames)  # lazy: unused on a cache hit

    def get_next(self):
        return next(self.items, None)


def session(model, threads: int = 2):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    return ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])


def deviation(refs: list[np.ndarray], sess, inp: str, out: str, xs: list[np.ndarray]) -> tuple[float, float, float]:
    """(max, median of per-frame max, mean abs) of |sess(x) − ref| over the frames."""
    devs, means = [], []
    for x, a in zip(xs, refs):
        d = np.abs(sess.run([out], {inp: x})[0] - a)
        devs.append(float(d.max()))
        means.append(float(d.mean()))
    return max(devs), float(np.median(devs)), float(np.mean(means))


def bench(src: str, dst: str, inp: str, out: str, x: np.ndarray, rounds: int) -> list[str]:
    """Interleaved timing (src, dst, src, …) at 2 and 1 intra-op threads; report lines."""
    import statistics

    lines = []
    for nt in (2, 1):
        sess = [session(m, nt) for m in (src, dst)]
        for s in sess:
            for _ in range(2):
                s.run([out], {inp: x})
        ts: list[list[float]] = [[], []]
        for _ in range(rounds):
            for i, s in enumerate(sess):
                for _ in range(2):
                    t0 = time.perf_counter()
                    s.run([out], {inp: x})
                    ts[i].append(time.perf_counter() - t0)
        a, b = (statistics.median(t) for t in ts)
        lines.append(
            f"{nt} thread{'s' if nt > 1 else ''}: fp32 {a * 1e3:.1f} ms ({1 / a:.2f} FPS), "
            f"int8 {b * 1e3:.1f} ms ({1 / b:.2f} FPS), speed-up {a / b:.2f}"
        )
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    if "--self-check" in sys.argv[1:]:
        from udepth.ptq import equalize_self_check, layout_self_check

        fails = equalize_self_check() + layout_self_check()
        print("self-check: " + ("all passed" if not fails else f"{len(fails)} FAILED: {', '.join(fails)}"))
        return 1 if fails else 0
    ap.add_argument("--self-check", action="store_true", help="self-test --equalize-concats and the layout hint, exit")
    ap.add_argument(
        "--src", required=True, help="folder from export_udepth.py (its manifest.fp32.toml if present, else manifest.toml)"
    )
    ap.add_argument("--out", required=True)
    ap.add_argument("--name", help="manifest name (default: <source name>-int8)")
    ap.add_argument(
        "--calib-dir",
        action="append",
        help="folder of real images for calibration (repeatable; read at export time only)",
    )
    ap.add_argument("--calib-synthetic", type=int, default=8, help="synthetic calibration frames")
    ap.add_argument("--calib-limit", type=int, default=16, help="max images taken from each --calib-dir")
    ap.add_argument("--calib-method", choices=("minmax", "percentile", "entropy"), default="minmax")
    ap.add_argument("--calib-percentile", type=float, default=99.999, help="with --calib-method percentile")
    ap.add_argument(
        "--calib-cache",
        help="JSON file of calibrated tensor ranges: written when absent, reused when present "
        "(same --calib-method; ranges of the graph handed to the quantiser, so delete it when the source, "
        "--split-concat or --equalize-concats changes)",
    )
    ap.add_argument(
        "--keep-fp32",
        default="head,transformer,stem,auto",
        help=f"comma list of node groups or node-name prefixes ('/decoder/up5/') left in fp32 "
        f"({', '.join(GROUPS)}; 'none'); add 'auto' to then keep further blocks in fp32 "
        "(per-block scan on calibration frames; order: --auto-order) until the deviation is within "
        "--auto-target × --max-dev or --auto-max-fp32 is reached",
    )
    ap.add_argument(
        "--auto-max-fp32",
        type=float,
        default=0.75,
        metavar="SHARE",
        help="with 'auto': stop before the conv MACs left in fp32 exceed this share (default 0.75)",
    )
    ap.add_argument(
        "--auto-order",
        choices=("cost", "deviation"),
        default="cost",
        help="with 'auto': the order blocks move to fp32 in. cost (default): by the deviation a block "
        "causes alone per share of the conv MACs it costs in fp32, max / (share + 0.02), so cheap "
        "sensitive blocks go first, and once the target is met those added on the way (of at least 0.5 %% of "
        "the MACs) are tried back in int8, largest first; deviation: most sensitive first, whatever it costs",
    )
    ap.add_argument(
        "--auto-refine",
        action="store_true",
        help="with 'auto': a second pass gives single convs of the added blocks back to int8 while the "
        "calibration frames stay within the target (faster, but fits those few frames: the held-out "
        "gate failed it on the authors'-init stand-in)",
    )
    ap.add_argument(
        "--auto-target",
        type=float,
        default=0.8,
        metavar="FRACTION",
        help="with 'auto': stop once the selection frames' max deviation is below FRACTION × --max-dev",
    )
    ap.add_argument(
        "--activations",
        choices=("u8", "u16"),
        default="u8",
        help="activation type: u8 (fast int8 kernels) or u16 (more accurate, runs slower than fp32 on CPU)",
    )
    ap.add_argument(
        "--bias-correction",
        action="store_true",
        help="fold each quantised conv's expected int8 weight-rounding shift, (W_q - W)·E[x], into its bias",
    )
    ap.add_argument(
        "--split-concat",
        action="store_true",
        help="rewrite each decoder block's conv over [upsampled, skip] as two convs + Add (exact in fp32), "
        "so each input gets its own int8 scale",
    )
    ap.add_argument(
        "--equalize-concats",
        type=float,
        default=0.5,
        metavar="ALPHA",
        help="before quantising, shrink the wider half of each decoder concat [upsampled, skip] by "
        "(its range / the other's) ** ALPHA (exact in fp32; udepth/ptq.py equalize_decoder_concats; 0 = off)",
    )
    ap.add_argument("--eval-dir", action="append", help="folder of real images for the deviation check (repeatable)")
    ap.add_argument("--eval-synthetic", type=int, default=4)
    ap.add_argument("--max-dev", type=float, default=0.01, help="fail above this max |int8 - fp32|")
    ap.add_argument(
        "--noise-floor",
        type=float,
        default=0.5,
        metavar="STEPS",
        help="conditioning check: fp32 deviation under ±STEPS/255 uniform input noise (0 = skip)",
    )
    ap.add_argument(
        "--sensitivity", action="store_true", help="also quantise each block alone and report the deviation it causes"
    )
    ap.add_argument(
        "--sensitivity-frames",
        type=int,
        default=16,
        help="calibration frames the per-block scan and 'auto' judge by (default 16: with 6, 'auto' met its "
        "target on them and the held-out gate still failed)",
    )
    ap.add_argument("--bench", type=int, default=0, metavar="ROUNDS", help="time fp32 vs int8 interleaved")
    args = ap.parse_args()

    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    # an export whose INT8 passed serves model.int8.onnx from manifest.toml; its fp32 graph is
    # what gets quantised (again), named by manifest.fp32.toml
    src_manifest = os.path.join(args.src, "manifest.fp32.toml")
    if not os.path.isfile(src_manifest):
        src_manifest = os.path.join(args.src, "manifest.toml")
    if not os.path.isfile(src_manifest):
        ap.error(f"{args.src} has no manifest.fp32.toml or manifest.toml: give a folder written by export_udepth.py")
    with open(src_manifest, "rb") as f:
        man = tomllib.load(f)
    src_model = os.path.join(args.src, man["file"])
    src_ops = {n.op_type for n in onnx.load(src_model, load_external_data=False).graph.node}
    if src_ops & {"QuantizeLinear", "QLinearConv"}:
        ap.error(f"{src_model} (from {src_manifest}) is already quantised: give the fp32 export")
    inp, outp = man["input"], man["output"]
    w, h = man["input_size"]
    space = man["input_space"]
    groups = [g for g in args.keep_fp32.split(",") if g and g not in ("none", "auto")]
    auto = "auto" in args.keep_fp32.split(",")
    initial_groups = list(groups)
    for g in groups:
        if g not in GROUPS and not g.startswith("/"):
            ap.error(f"unknown group {g!r}")
    matchers = [group_matcher(g) for g in groups]
    method = {
        "minmax": CalibrationMethod.MinMax,
        "percentile": CalibrationMethod.Percentile,
        "entropy": CalibrationMethod.Entropy,
    }[args.calib_method]
    act_type = {"u8": QuantType.QUInt8, "u16": QuantType.QUInt16}[args.activations]
    extra = {"ActivationSymmetric": False, "WeightSymmetric": True}
    if args.calib_method == "percentile":
        extra["CalibPercentile"] = args.calib_percentile

    def settings_text() -> str:
        return (
            f"calibration {args.calib_method}"
            + (f" {args.calib_percentile}" if args.calib_method == "percentile" else "")
            + f", activations {args.activations}, weights int8 per channel"
            + f", bias correction {'on' if args.bias_correction else 'off'}"
            + (", decoder concats split" if args.split_concat else "")
            + (f", concats equalised ({', '.join(equalized)})" if equalized else "")
            + f", fp32 kept: {', '.join(g for g in groups if not g.startswith('-')) or 'none'}"
            + "".join(f", back in int8: {g[1:]}" for g in groups if g.startswith("-"))
        )

    equalized: list[str] = []
    settings = settings_text()

    # held-out frames (different seed; optional real images), raw and stretched
    held = frames_from(args.eval_dir, args.eval_synthetic, 2002, w, h, 10_000)
    held += [stretch(f) for f in held]
    held_x = [batch_nchw([f], space) for f in held]
    ref_sess = session(src_model)
    refs = [ref_sess.run([outp], {inp: x})[0] for x in held_x]

    os.makedirs(args.out, exist_ok=True)
    out_model = os.path.join(args.out, "model.onnx")
    notes_extra: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        pre = os.path.join(tmp, "pre.onnx")
        quant_pre_process(src_model, pre, skip_symbolic_shape=True)
        if args.split_concat:
            model = onnx.load(pre)
            k = split_decoder_concats(model)
            onnx.save(model, pre)
            del model
            print(f"split the concat input of {k} decoder convs")
        calib = frames_from(args.calib_dir, args.calib_synthetic, 1001, w, h, args.calib_limit)
        calib += [stretch(f) for f in calib]
        if args.equalize_concats > 0:
            model = onnx.load(pre)
            want = sorted({t for _cat, _conv, up, skip in decoder_concats(model) for t in (up, skip)})
            if want:
                feeds = ({inp: batch_nchw([f], space)} for f in calib)
                changed = equalize_decoder_concats(model, tensor_ranges(pre, want, feeds), args.equalize_concats)
                onnx.save(model, pre)
                equalized += [f"{c.split('/')[2]} {side} 1/{f:.2f}" for c, side, f in changed]
                settings = settings_text()
            del model
        names = [n.name for n in onnx.load(pre, load_external_data=False).graph.node]
        exclude = [n for n in names if any(m(n) for m in matchers)]
        cache = args.calib_cache or os.path.join(tmp, "ranges.json")
        reused = os.path.isfile(cache)
        print(
            f"{'reusing ranges from ' + cache if reused else f'calibrating on {len(calib)} frames'}; "
            f"{len(exclude)} nodes kept fp32; {settings}"
        )

        def quantize(model_in: str, model_out: str, excl: list[str]) -> None:
            quantize_static(
                model_in,
                model_out,
                Reader(inp, calib, space),
                quant_format=QuantFormat.QDQ,
                per_channel=True,
                activation_type=act_type,
                weight_type=QuantType.QInt8,
                nodes_to_exclude=excl,
                calibrate_method=method,
                # (CalibMaxIntermediateOutputs is not used: in ORT 1.31 it drops the batches it
                # should merge; MinMax keeps only per-tensor min/max outputs, so memory is small)
                extra_options=extra,
                calibration_cache_path=cache,
            )

        t0 = time.time()
        pre_model = onnx.load(pre)
        if args.bias_correction:
            conv_nodes = [n for n in pre_model.graph.node if n.op_type == "Conv" and len(n.input) == 3]
            tensors = sorted({n.input[0] for n in conv_nodes})
            feeds = ({inp: batch_nchw([f], space)} for f in calib)
            input_means = dict(zip(tensors, channel_means(pre, tensors, feeds)))

        def quantized_input(excl: list[str]) -> str:
            """The graph handed to the quantiser: with --bias-correction, the fp32 biases of the
            convs that will be int8 carry their weight-rounding correction."""
            if not args.bias_correction:
                return pre
            model = onnx.load(pre)
            skip = set(excl)
            convs = [n for n in model.graph.node if n.op_type == "Conv" and len(n.input) == 3 and n.name not in skip]
            worst = correct_weight_rounding_bias(model, input_means, convs)
            path = os.path.join(tmp, "pre-bias-corrected.onnx")
            onnx.save(model, path)
            print(f"bias correction: {len(convs)} convs, largest per-channel shift removed {worst:.3g}")
            return path

        quantize(quantized_input(exclude), out_model, exclude)
        print(f"quantised in {time.time() - t0:.0f}s -> {out_model} ({os.path.getsize(out_model) / 1e6:.1f} MB)")

        if args.sensitivity or auto:
            # selection frames: calibration frames (the held-out ones stay for the final gate)
            k = max(1, min(args.sensitivity_frames, len(calib)))
            sel_x = [batch_nchw([calib[i]], space) for i in np.linspace(0, len(calib) - 1, k).round().astype(int)]
            sel_refs = [ref_sess.run([outp], {inp: x})[0] for x in sel_x]
            macs = conv_macs(pre_model)
            total_macs = sum(macs.values()) or 1

            def fp32_share(excl) -> float:
                return sum(macs.get(n, 0) for n in excl) / total_macs

            # each block's nodes, by its node-name prefix
            block_nodes = {b: {n for n in names if n.startswith(b)} for b in blocks(names)}
            trial = os.path.join(tmp, "trial.onnx")

            def selection_max(excl: list[str], path: str = trial) -> float:
                """Quantise with ``excl`` left in fp32 into ``path``; the selection frames' max deviation."""
                quantize(quantized_input(excl), path, excl)
                return deviation(sel_refs, session(path), inp, outp, sel_x)[0]

            target = args.auto_target * args.max_dev
            if auto:
                kept = set(exclude)
                cur = deviation(sel_refs, session(out_model), inp, outp, sel_x)[0]
                print(f"auto: start, selection max {cur:.4f} (target {target:.4f}), fp32 share {fp32_share(kept):.2f}")
            rows = []
            if args.sensitivity or (auto and cur > target):
                one = os.path.join(tmp, "one.onnx")
                for b in block_nodes:
                    # (the scan quantises the plain graph: bias correction, if asked for, comes after)
                    quantize(pre, one, [n for n in names if n not in block_nodes[b]])
                    mx, _med, mean = deviation(sel_refs, session(one), inp, outp, sel_x)
                    rows.append((mx, mean, b))
                print(f"sensitivity (each block alone in int8, rest fp32; {k} calibration frames):")
                for mx, mean, b in sorted(rows, reverse=True):
                    share = fp32_share(block_nodes[b])
                    print(f"  {b:34s} max {mx:.4f}  mean abs {mean:.5f}  ({100 * share:.1f}% of conv MACs)")

        if auto:

            def priority(row) -> float:
                mx, _mean, b = row
                if args.auto_order == "deviation":
                    return mx
                # a block's fp32 cost is its share of the conv MACs; the floor keeps a block of
                # almost no MACs from winning on a deviation near zero
                return mx / (fp32_share(block_nodes[b]) + AUTO_COST_FLOOR)

            for _mx, _mean, b in sorted(rows, key=priority, reverse=True):
                if cur <= target:
                    break
                if block_nodes[b] <= kept:
                    continue
                share = fp32_share(kept | block_nodes[b])
                if share > args.auto_max_fp32:
                    print(f"auto: stop before {b}: fp32 share would be {share:.2f}")
                    break
                kept |= block_nodes[b]
                groups.append(b)
                exclude = sorted(kept)
                cur = selection_max(exclude, out_model)
                print(f"auto: + {b} in fp32 -> selection max {cur:.4f}, fp32 share {fp32_share(kept):.2f}")
            added = [g for g in groups if g.startswith("/") and g not in initial_groups]
            if args.auto_order == "cost" and cur <= target and len(added) > 1:
                # the cheap blocks went first and may not all be needed once the expensive one
                # that met the target is in fp32: give each back to int8 (largest first, those
                # of at least AUTO_PRUNE_MIN of the MACs) while the target still holds
                shares = {b: fp32_share(block_nodes[b]) for b in added[:-1]}
                for b in sorted((b for b in shares if shares[b] >= AUTO_PRUNE_MIN), key=lambda b: -shares[b]):
                    excl = sorted(kept - block_nodes[b])
                    got = selection_max(excl)
                    back = got <= target
                    if back:
                        kept, cur = set(excl), got
                        shutil.copyfile(trial, out_model)
                        groups.remove(b)
                    print(f"auto: {b} back in int8 -> selection max {got:.4f}: {'kept' if back else 'fp32 again'}")
                exclude = sorted(kept)
                added = [g for g in groups if g.startswith("/") and g not in initial_groups]
            if args.auto_refine and added and cur <= target:
                # per conv: give each conv of the added blocks back to int8, largest first,
                # keeping the change when the selection frames stay within the target
                convs = sorted(
                    (n for n in kept if macs.get(n) and any(n in block_nodes[b] for b in added)),
                    key=lambda n: (-macs[n], n),  # (by name among equals: set order varies per run)
                )
                for n in convs:
                    excl = sorted(kept - {n})
                    got = selection_max(excl)
                    if got <= target:
                        kept.discard(n)
                        shutil.copyfile(trial, out_model)
                        cur = got
                        groups.append(f"-{n}")
                    print(
                        f"auto-refine: {n} in int8 -> selection max {got:.4f}: "
                        f"{'kept in int8' if got <= target else 'back to fp32'}"
                    )
                exclude = sorted(kept)
            settings = settings_text()
            print(f"auto: chose {settings}; fp32 share of conv MACs {fp32_share(kept):.2f}")

    final = onnx.load(out_model)
    hinted = blocked_layout_hints(final)
    if hinted:
        onnx.save(final, out_model)
        print(f"layout: identity depthwise conv before {', '.join(hinted)} (fp32 after int8: NCHWc upsample)")
    del final
    q8 = session(out_model)
    max_dev, med_dev, mean_dev = deviation(refs, q8, inp, outp, held_x)
    print(
        f"deviation int8 vs fp32 on {len(held)} held-out frames: max {max_dev:.4f} "
        f"(median of per-frame max {med_dev:.4f}), mean abs {mean_dev:.5f}"
    )
    if args.noise_floor > 0:
        amp = args.noise_floor / 255.0
        nmax, nmean = input_noise_deviation(lambda x: ref_sess.run([outp], {inp: x})[0], held_x, refs, amp)
        print(
            f"conditioning: fp32 graph under ±{args.noise_floor:g}/255 input noise moves max {nmax:.4f}, "
            f"mean abs {nmean:.5f}"
        )
        notes_extra.append(f"fp32 under ±{args.noise_floor:g}/255 input noise: max {nmax:.4f}; mean {nmean:.5f}")
        if nmax > args.max_dev:
            print(
                f"  the fp32 network itself moves more than --max-dev {args.max_dev} under input noise "
                "below one 8-bit step: it is ill-conditioned, so int8 in the blocks near its input or "
                "output will likely exceed --max-dev (see --sensitivity; 'auto' keeps them in fp32)"
            )
    if args.bench > 0:
        for line in bench(src_model, out_model, inp, outp, held_x[0], args.bench):
            print("bench " + line)

    name = args.name or f"{man['name']}-int8"
    write_manifest(
        args.out,
        name=name,
        space=space,
        input_size=(w, h),
        notes=[
            f"INT8 QDQ of {os.path.abspath(args.src)} by tools/optimize_udepth.py ({settings}; {len(calib)} calibration frames)",
            f"max |int8 - fp32| on {len(held)} held-out frames: {max_dev:.4f}; mean {mean_dev:.5f}",
            *notes_extra,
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
