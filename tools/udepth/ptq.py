"""Post-training quantisation helpers for tools/optimize_udepth.py.

- ``channel_means``: per-channel means of any tensors of a graph over a set of frames (the
  graph is run with those tensors added as outputs);
- ``correct_weight_rounding_bias``: bias correction in the sense of Nagel et al. (2019, "Data-
  free quantization through weight equalization and bias correction"), with measured input
  statistics: int8 rounding of a conv's weights shifts its expected output by
  ``(W_q − W) · E[x]`` per output channel; subtracting that from the fp32 bias before
  quantising removes the shift (only the layer's own weight-rounding error, so the
  corrections of successive layers do not double-count);
- ``blocks``: the network's blocks as node-name prefixes, for the per-block sensitivity scan;
- ``input_noise_deviation``: how far the fp32 graph itself moves when its input is perturbed
  below the 8-bit step — a floor for what any 8-bit scheme can reach.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np


def _session(model, threads: int):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    return ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])


def _probe(model: str | bytes, tensors: list[str], threads: int):
    """A session of the graph (a path or serialised bytes) with ``tensors`` added as outputs."""
    import onnx

    m = onnx.load_from_string(model) if isinstance(model, bytes) else onnx.load(model)
    have = {o.name for o in m.graph.output}
    for t in tensors:
        if t not in have:
            m.graph.output.append(onnx.ValueInfoProto(name=t))
    return _session(m.SerializeToString(), threads)


def _nchw_shapes(model) -> dict[str, tuple[int, int, int]]:
    """(channels, height, width) of each 4-D tensor whose channel count shape inference knows."""
    import onnx

    inferred = onnx.shape_inference.infer_shapes(model)
    shapes = {}
    for vi in list(inferred.graph.value_info) + list(inferred.graph.input):
        dims = vi.type.tensor_type.shape.dim
        if len(dims) == 4 and dims[1].dim_value:
            shapes[vi.name] = (dims[1].dim_value, dims[2].dim_value, dims[3].dim_value)
    return shapes


def _check(fails: list[str], name: str, ok: bool, detail: str) -> None:
    """Print one self-check line; a failed check's name goes into ``fails``."""
    print(f"  {'ok ' if ok else 'FAIL'} {name}: {detail}")
    if not ok:
        fails.append(name)


def _links(model) -> tuple[dict, dict[str, list]]:
    """(producer of each tensor, consumers of each tensor: one entry per input slot)."""
    producer, consumers = {}, {}
    for n in model.graph.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
        for o in n.output:
            producer[o] = n
    return producer, consumers


def channel_means(model_path: str, tensors: list[str], feeds: Iterable[dict], threads: int = 2) -> list[np.ndarray]:
    """Mean over batch and space of each named NCHW tensor, averaged over the feeds."""
    sess = _probe(model_path, tensors, threads)
    acc: list[np.ndarray] | None = None
    n = 0
    for feed in feeds:
        outs = sess.run(tensors, feed)
        means = [o.mean(axis=tuple(i for i in range(o.ndim) if i != 1), dtype=np.float64) for o in outs]
        acc = means if acc is None else [a + b for a, b in zip(acc, means)]
        n += 1
    if acc is None:
        raise ValueError("no frames")
    return [a / n for a in acc]


def int8_symmetric(w: np.ndarray) -> np.ndarray:
    """Weights as ONNX Runtime's per-output-channel symmetric int8 quantiser rounds them."""
    m = np.abs(w).reshape(w.shape[0], -1).max(axis=1)
    s = np.where(m > 0, m / 127.0, 1.0).reshape((-1,) + (1,) * (w.ndim - 1))
    return np.clip(np.round(w / s), -127, 127) * s


def correct_weight_rounding_bias(model, input_means: dict[str, np.ndarray], convs: list) -> float:
    """Fold ``−(W_q − W)·E[x]`` into the bias of each conv in ``convs`` (nodes of ``model``).

    Returns the largest correction. Each corrected conv gets its own bias initializer: the
    exporter deduplicates equal biases (e.g. zero vectors) into one shared tensor.
    """
    from onnx import numpy_helper

    inits = {i.name: i for i in model.graph.initializer}
    worst = 0.0
    for n in convs:
        w = numpy_helper.to_array(inits[n.input[1]]).astype(np.float64)
        groups = next((a.i for a in n.attribute if a.name == "group"), 1)
        o, ig = w.shape[:2]
        dsum = (int8_symmetric(w) - w).sum(axis=(2, 3)).reshape(groups, o // groups, ig)
        mx = input_means[n.input[0]].reshape(groups, ig)  # input channels are group-major
        delta = np.einsum("goi,gi->go", dsum, mx).reshape(o)
        bias = numpy_helper.to_array(inits[n.input[2]]).astype(np.float64) - delta
        name = f"{n.name}/bias_corrected"
        model.graph.initializer.append(numpy_helper.from_array(bias.astype(np.float32), name))
        n.input[2] = name
        worst = max(worst, float(np.abs(delta).max()))
    return worst


def blocks(node_names: list[str]) -> list[str]:
    """Node-name prefixes of UDepth's blocks, in forward order (those present in the graph)."""
    cand = [f"/encoder/features.{i}/" for i in range(19)]
    cand += ["/decoder/conv2/"] + [f"/decoder/up{i}/" for i in range(6)]
    cand += ["/adaptive_bins_layer/conv3x3/"]
    return [c for c in cand if any(n.startswith(c) for n in node_names)]


def input_noise_deviation(
    run: Callable[[np.ndarray], np.ndarray], inputs: list[np.ndarray], refs: list[np.ndarray], amp: float, seed: int = 0
) -> tuple[float, float]:
    """(max, mean) |run(x + u) − run(x)| with u uniform in ±amp, over the given inputs."""
    rng = np.random.default_rng(seed)
    mx, means = 0.0, []
    for x, ref in zip(inputs, refs):
        d = np.abs(run(x + rng.uniform(-amp, amp, x.shape).astype(np.float32)) - ref)
        mx = max(mx, float(d.max()))
        means.append(float(d.mean()))
    return mx, float(np.mean(means))


def conv_macs(model) -> dict[str, int]:
    """Multiply-accumulates per Conv node (batch 1), from ONNX shape inference."""
    import onnx

    inferred = onnx.shape_inference.infer_shapes(model)
    shapes = {}
    for vi in list(inferred.graph.value_info) + list(inferred.graph.output):
        dims = [d.dim_value for d in vi.type.tensor_type.shape.dim]
        shapes[vi.name] = dims
    inits = {i.name: list(i.dims) for i in model.graph.initializer}
    out = {}
    for n in model.graph.node:
        if n.op_type != "Conv" or n.input[1] not in inits:
            continue
        dims = shapes.get(n.output[0])
        if not dims or len(dims) != 4 or not all(dims[2:]):
            continue
        out[n.name] = int(np.prod(inits[n.input[1]])) * dims[2] * dims[3]
    return out


def split_decoder_concats(model) -> int:
    """Rewrite each decoder block's ``convA(concat[up, skip])`` as ``convA_up(up) + convA_skip(skip)``.

    Exact in fp32 (the weights are sliced along the input channels; the bias stays on the
    first half). What it buys is quantisation: a conv has one activation scale for its whole
    input, and in the concatenation the skip features can span a far wider range than the
    upsampled decoder path (on the authors'-init stand-in, ±12 against −0.4…1.9 before
    ``up5``), which then gets only a few dozen uint8 levels. Split, each half has its own
    scale. Returns the number of blocks rewritten.
    """
    import onnx
    from onnx import helper, numpy_helper

    shapes = _nchw_shapes(model)
    inits = {i.name: i for i in model.graph.initializer}
    producer, consumers = _links(model)
    done = 0
    nodes = list(model.graph.node)
    for conv in nodes:
        if conv.op_type != "Conv" or not conv.name.endswith("/convA/Conv") or len(conv.input) != 3:
            continue
        cat = producer.get(conv.input[0])
        if cat is None or cat.op_type != "Concat" or len(cat.input) != 2 or len(consumers.get(cat.output[0], [])) != 1:
            continue
        up, skip = cat.input
        if skip not in shapes:  # (a Resize output's shape may not be inferred; the skip's is)
            continue
        w = numpy_helper.to_array(inits[conv.input[1]])
        c_up = w.shape[1] - shapes[skip][0]
        base = conv.name[: -len("/Conv")]
        w_up, w_skip = f"{base}/weight_up", f"{base}/weight_skip"
        zero = f"{base}/bias_zero"
        model.graph.initializer.extend(
            [
                numpy_helper.from_array(np.ascontiguousarray(w[:, :c_up]), w_up),
                numpy_helper.from_array(np.ascontiguousarray(w[:, c_up:]), w_skip),
                numpy_helper.from_array(np.zeros(w.shape[0], dtype=w.dtype), zero),
            ]
        )
        attrs = list(conv.attribute)
        a = helper.make_node("Conv", [up, w_up, conv.input[2]], [f"{base}/up_out"], name=f"{base}/Conv_up")
        b = helper.make_node("Conv", [skip, w_skip, zero], [f"{base}/skip_out"], name=f"{base}/Conv_skip")
        a.attribute.extend(attrs)
        b.attribute.extend(attrs)
        add = helper.make_node("Add", [a.output[0], b.output[0]], [conv.output[0]], name=f"{base}/Add")
        # record the new tensors' shapes (the upsampled input's is not inferred) for MAC counts
        _c, hs, ws = shapes[skip]
        for t in (a.output[0], b.output[0]):
            model.graph.value_info.append(
                helper.make_tensor_value_info(t, onnx.TensorProto.FLOAT, ["batch", int(w.shape[0]), hs, ws])
            )
        idx = list(model.graph.node).index(conv)
        model.graph.node.remove(conv)
        model.graph.node.remove(cat)
        idx = min(idx, len(model.graph.node))
        for k, node in enumerate((a, b, add)):
            model.graph.node.insert(idx - 1 + k if idx > 0 else k, node)
        done += 1
    return done


def tensor_ranges(
    model: str | bytes, tensors: list[str], feeds: Iterable[dict], threads: int = 2
) -> dict[str, tuple[float, float]]:
    """(min, max) of each named tensor over the feeds (the graph, a path or serialised bytes,
    run with them as outputs)."""
    sess = _probe(model, tensors, threads)
    out: dict[str, tuple[float, float]] = {}
    for feed in feeds:
        for t, o in zip(tensors, sess.run(tensors, feed)):
            lo, hi = float(o.min()), float(o.max())
            if t in out:
                lo, hi = min(lo, out[t][0]), max(hi, out[t][1])
            out[t] = (lo, hi)
    if not out:
        raise ValueError("no frames")
    return out


def decoder_concats(model) -> list[tuple]:
    """(concat node, its conv, upsampled input, skip input) for each decoder block."""
    producer, consumers = _links(model)
    out = []
    for cat in model.graph.node:
        if cat.op_type != "Concat" or len(cat.input) != 2 or not cat.name.startswith("/decoder/up"):
            continue
        up, skip = cat.input
        # the upsampled path ends in a bilinear Resize, or in the previous block's LeakyReLU
        # where the export dropped a same-size (identity) resize (``up1`` at 640×480)
        if producer.get(up) is None or producer[up].op_type not in ("Resize", "LeakyRelu"):
            continue
        convs = [c for c in consumers.get(cat.output[0], []) if c.op_type != "Shape"]
        if len(convs) == 1 and convs[0].op_type == "Conv":
            out.append((cat, convs[0], up, skip))
    return out


def equalize_decoder_concats(
    model, ranges: dict[str, tuple[float, float]], alpha: float = 0.5
) -> list[tuple[str, str, float]]:
    """Shrink the wider half of each decoder block's concatenation towards the narrower one;
    exact in fp32. Returns (concat name, "skip" or "up", factor) for each change.

    A conv reads its whole input with one uint8 scale, so in ``convA(concat[up, skip])`` the
    wider half sets the step for both: on the trained stand-in the skip before ``up5`` spans
    21 against the upsampled path's 3.6, and that one rounding was the largest single source
    of INT8 error (alone, 0.015 of the map's max deviation). The wider tensor is divided by
    ``s = (wide range / narrow range) ** alpha`` where it is produced and multiplied back where
    it is read:

    - a skip is written by a linear conv (MobileNetV2's projections), or by a residual Add of
      such convs: their rows and biases take 1/s, every other conv reading those tensors takes
      s on its weights (a residual branch that does both keeps its weights, its bias shrinks);
    - the upsampled path is the previous block's conv → LeakyReLU (→ bilinear Resize), all
      positively homogeneous: that conv's rows and bias take 1/s;
    - ``convA``'s columns of that half take s.

    One number per tensor, so every conv's per-output-channel int8 weight scales stay as they
    were except ``convA``'s, whose scaled columns grow by ``s`` relative to the others:
    ``alpha`` balances that weight rounding against the activation rounding (0.5, the geometric
    mean, as in cross-layer equalisation; 1 matches the ranges). A half made any other way, or
    read by anything but a conv, a node of its own chain or ``Shape``, is left alone.
    """
    from onnx import numpy_helper

    inits = {i.name: i for i in model.graph.initializer}
    producer, consumers = _links(model)

    def chain(t: str, convs: list, passed: list, tensors: list) -> bool:
        """The linear producers of ``t``: convs write it; Adds pass the scale to both inputs,
        Resize and LeakyRelu/Relu (positively homogeneous) to their data input."""
        p = producer.get(t)
        tensors.append(t)
        if p is None:
            return False
        if p.op_type == "Conv" and p.input[1] in inits:
            convs.append(p)
            return True
        if p.op_type == "Add":
            passed.append(p)
            return all(chain(i, convs, passed, tensors) for i in p.input)
        if p.op_type in ("Resize", "LeakyRelu", "Relu"):
            passed.append(p)
            return chain(p.input[0], convs, passed, tensors)
        return False

    def arr(name: str) -> np.ndarray:
        return numpy_helper.to_array(inits[name]).astype(np.float32)

    def put(name: str, a: np.ndarray) -> None:
        inits[name].CopyFrom(numpy_helper.from_array(a.astype(np.float32), name))

    def width(t: str) -> float:
        return max(ranges[t][1], 0.0) - min(ranges[t][0], 0.0)

    done = []
    for cat, conv_a, up, skip in decoder_concats(model):
        if up not in ranges or skip not in ranges or min(width(up), width(skip)) <= 0:
            continue
        wide, narrow, side = (skip, up, "skip") if width(skip) > width(up) else (up, skip, "up")
        s = float((width(wide) / width(narrow)) ** alpha)
        if s < 1.05:
            continue
        convs, passed, tensors = [], [], []
        if not chain(wide, convs, passed, tensors):
            continue
        readers, ok = [], True
        for t in tensors:
            for c in consumers.get(t, []):
                if c in passed or c is cat or c.op_type == "Shape":
                    continue
                if c.op_type == "Conv" and c.input[0] == t and c.input[1] in inits:
                    readers.append(c)
                else:
                    ok = False
        # weight multipliers: producers write 1/s, readers take it back (a conv that does both,
        # the residual branch of an Add, keeps its weights; its bias shrinks)
        mult: dict[str, float] = {}
        for p in convs:
            mult[p.input[1]] = mult.get(p.input[1], 1.0) / s
        for c in readers:
            mult[c.input[1]] = mult.get(c.input[1], 1.0) * s
        if not ok or any(len(consumers[n]) != 1 for n in [*mult, conv_a.input[1]]) or conv_a.input[1] in mult:
            continue  # (a weight shared with another node cannot be scaled for one of them)
        for name, f in mult.items():
            put(name, arr(name) * f)
        for p in convs:
            if len(p.input) > 2 and p.input[2]:
                bias = arr(p.input[2]) / s
                if len(consumers[p.input[2]]) == 1:
                    put(p.input[2], bias)
                else:  # the exporter shares equal biases (zero vectors) between convs: give this one its own
                    name = f"{p.name}/bias_equalized"
                    model.graph.initializer.append(numpy_helper.from_array(bias, name))
                    inits[name] = model.graph.initializer[-1]
                    consumers[p.input[2]].remove(p)
                    consumers[name] = [p]
                    p.input[2] = name
        w = arr(conv_a.input[1])
        c = inits[convs[0].input[1]].dims[0]  # the half's channels: its producers' outputs
        if side == "skip":
            w[:, w.shape[1] - c :] *= s
        else:
            w[:, :c] *= s
        put(conv_a.input[1], w)
        done.append((cat.name, side, s))
    return done


def equalize_self_check() -> list[str]:
    """Small graphs shaped like a UDepth decoder block: the skip is a residual Add of two convs,
    read by a third conv; the upsampled path is conv → LeakyReLU → Resize; both are
    concatenated into ``convA``. Once with the skip wider, once with the upsampled path wider.
    Returns the names of the failed checks (printed as they run)."""
    from onnx import TensorProto, helper, numpy_helper

    fails: list[str] = []

    for wide, gain_skip, gain_up in (("skip", 4.0, 0.3), ("up", 0.2, 6.0)):
        rng = np.random.default_rng(3)
        f32 = lambda *s: rng.normal(0, 1, s).astype(np.float32)  # noqa: E731
        w = {
            "wp": f32(4, 3, 1, 1) * gain_skip,
            "bp": f32(4),
            "wq": f32(4, 4, 3, 3) * 0.5,
            "bq": f32(4),
            "wr": f32(2, 4, 1, 1),
            "br": f32(2),
            "wd": f32(2, 2, 1, 1) * gain_up,
            "bd": f32(2),
            "wa": f32(3, 6, 3, 3),
            "ba": f32(3),
            "scales": np.array([1, 1, 2, 2], np.float32),
        }
        conv = lambda i, wt, b, o, name, pad=0: helper.make_node(  # noqa: E731
            "Conv", [i, wt, b], [o], name=name, pads=[pad] * 4
        )
        nodes = [
            conv("x", "wp", "bp", "p", "/encoder/features.1/conv/Conv"),
            conv("p", "wq", "bq", "q", "/encoder/features.2/conv/Conv", 1),
            helper.make_node("Add", ["p", "q"], ["skip"], name="/encoder/features.2/Add"),
            conv("skip", "wr", "br", "r", "/encoder/features.3/conv/Conv"),
            conv("d", "wd", "bd", "dc", "/decoder/up4/convB/Conv"),
            helper.make_node("LeakyRelu", ["dc"], ["dl"], name="/decoder/up4/leakyreluB/LeakyRelu", alpha=0.2),
            helper.make_node("Resize", ["dl", "", "scales"], ["up"], name="/decoder/up5/Resize", mode="linear"),
            helper.make_node("Concat", ["up", "skip"], ["cat"], name="/decoder/up5/Concat_2", axis=1),
            conv("cat", "wa", "ba", "a", "/decoder/up5/convA/Conv", 1),
        ]
        graph = helper.make_graph(
            nodes,
            "g",
            [
                helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 8, 8]),
                helper.make_tensor_value_info("d", TensorProto.FLOAT, [1, 2, 4, 4]),
            ],
            [helper.make_tensor_value_info(t, TensorProto.FLOAT, None) for t in ("a", "r")],
            [numpy_helper.from_array(v, k) for k, v in w.items()],
        )
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
        model.ir_version = 8
        feeds = [{"x": f32(1, 3, 8, 8), "d": f32(1, 2, 4, 4)} for _ in range(3)]
        before = model.SerializeToString()
        ranges = tensor_ranges(before, ["up", "skip"], feeds, threads=1)
        width = {t: max(ranges[t][1], 0) - min(ranges[t][0], 0) for t in ("up", "skip")}
        narrow = "up" if wide == "skip" else "skip"
        want = (width[wide] / width[narrow]) ** 0.5
        done = equalize_decoder_concats(model, ranges, 0.5)
        after = model.SerializeToString()
        _check(
            fails,
            f"wide {wide}: that half equalised, factor (range ratio) ** 0.5",
            len(done) == 1 and done[0][1] == wide and abs(done[0][2] - want) < 1e-6,
            f"{done} vs {want:.4f}",
        )
        a, b = _session(before, 1), _session(after, 1)
        dev = max(
            float(np.abs(x - y).max() / (np.abs(x).max() + 1e-9))
            for f in feeds
            for x, y in zip(a.run(None, f), b.run(None, f))
        )
        _check(fails, f"wide {wide}: outputs unchanged (relative)", dev < 1e-5, f"{dev:.2e}")
        new = tensor_ranges(after, [wide, narrow], feeds, threads=1)
        got = {t: max(new[t][1], 0) - min(new[t][0], 0) for t in (wide, narrow)}
        _check(
            fails,
            f"wide {wide}: its range divided by the factor, the other's kept",
            abs(got[wide] * want - width[wide]) < 1e-4 * width[wide]
            and abs(got[narrow] - width[narrow]) < 1e-5 * width[narrow],
            f"{got[wide]:.4f} × {want:.4f} vs {width[wide]:.4f}; {got[narrow]:.4f} vs {width[narrow]:.4f}",
        )
    return fails


def blocked_layout_hints(model) -> list[str]:
    """Put an identity depthwise 1×1 conv between each DequantizeLinear and a Resize that feeds
    fp32 work (``up5``'s upsample when ``up4`` is int8 and ``up5`` fp32). Returns the Resizes'
    names.

    Why: ONNX Runtime's NCHWc layout pass converts a Resize (constant scales), and the Concat
    after it, only when its input already comes from an NCHWc node, which a conv is and a
    DequantizeLinear is not. Without the conv the 240×320 upsample runs in plain NCHW and its
    112-channel concat is then reordered for ``convA``: ≈ 11 ms, against ≈ 4 ms with it
    (served stand-in, ≈ 4 % of the frame). The conv multiplies by 1 and adds 0, so the values
    are unchanged.
    """
    from onnx import helper, numpy_helper

    shapes = _nchw_shapes(model)
    inits = {i.name for i in model.graph.initializer}
    producer, consumers = _links(model)
    done = []
    for rs in list(model.graph.node):
        if rs.op_type != "Resize" or len(rs.input) < 3 or rs.input[2] not in inits:
            continue
        dq = producer.get(rs.input[0])
        if dq is None or dq.op_type != "DequantizeLinear" or rs.input[0] not in shapes:
            continue
        if any(c.op_type == "QuantizeLinear" for c in consumers.get(rs.output[0], [])):
            continue  # an int8 resize: its output is requantised, there is no fp32 layout to join
        c = shapes[rs.input[0]][0]
        base = f"{rs.name}/blocked_layout"
        model.graph.initializer.extend(
            [
                numpy_helper.from_array(np.ones((c, 1, 1, 1), np.float32), f"{base}/ones"),
                numpy_helper.from_array(np.zeros(c, np.float32), f"{base}/zeros"),
            ]
        )
        conv = helper.make_node(
            "Conv",
            [rs.input[0], f"{base}/ones", f"{base}/zeros"],
            [f"{base}/out"],
            name=base,
            group=c,
            kernel_shape=[1, 1],
        )
        rs.input[0] = conv.output[0]
        model.graph.node.insert(list(model.graph.node).index(rs), conv)
        done.append(rs.name)
    return done


def layout_self_check() -> list[str]:
    """DQ → Resize → Concat with an fp32 conv's output → conv: ``blocked_layout_hints`` inserts
    one conv and the outputs stay the same. Returns the names of the failed checks."""
    from onnx import TensorProto, helper, numpy_helper

    fails = []
    rng = np.random.default_rng(7)
    inits = {
        "s": np.array(0.05, np.float32),
        "zp": np.array(30, np.uint8),
        "scales": np.array([1, 1, 2, 2], np.float32),
        "wk": rng.normal(0, 1, (16, 3, 3, 3)).astype(np.float32),
        "bk": rng.normal(0, 1, 16).astype(np.float32),
        "wa": rng.normal(0, 1, (16, 32, 3, 3)).astype(np.float32),
        "ba": rng.normal(0, 1, 16).astype(np.float32),
    }
    nodes = [
        helper.make_node("DequantizeLinear", ["x", "s", "zp"], ["xf"], name="dq"),
        helper.make_node(
            "Resize",
            ["xf", "", "scales"],
            ["up"],
            name="/decoder/up5/Resize",
            mode="linear",
            coordinate_transformation_mode="align_corners",
        ),
        helper.make_node("Conv", ["img", "wk", "bk"], ["skip"], name="skip", pads=[1] * 4),
        helper.make_node("Concat", ["up", "skip"], ["cat"], name="cat", axis=1),
        helper.make_node("Conv", ["cat", "wa", "ba"], ["y"], name="convA", pads=[1] * 4),
    ]
    graph = helper.make_graph(
        nodes,
        "g",
        [
            helper.make_tensor_value_info("x", TensorProto.UINT8, [1, 16, 12, 16]),
            helper.make_tensor_value_info("img", TensorProto.FLOAT, [1, 3, 24, 32]),
        ],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)],
        [numpy_helper.from_array(v, k) for k, v in inits.items()],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    feed = {
        "x": rng.integers(0, 256, (1, 16, 12, 16)).astype(np.uint8),
        "img": rng.normal(0, 1, (1, 3, 24, 32)).astype(np.float32),
    }
    before = _session(model.SerializeToString(), 1).run(None, feed)[0]
    done = blocked_layout_hints(model)
    after = _session(model.SerializeToString(), 1).run(None, feed)[0]
    dev = float(np.abs(after - before).max() / np.abs(before).max())
    _check(fails, "layout hint: one conv before the Resize", done == ["/decoder/up5/Resize"], f"{done}")
    _check(fails, "layout hint: outputs unchanged (relative)", dev < 1e-6, f"{dev:.2e}")
    return fails
