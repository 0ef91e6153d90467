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


def channel_means(model_path: str, tensors: list[str], feeds: Iterable[dict], threads: int = 2) -> list[np.ndarray]:
    """Mean over batch and space of each named NCHW tensor, averaged over the feeds."""
    import onnx

    m = onnx.load(model_path)
    have = {o.name for o in m.graph.output}
    for t in tensors:
        if t not in have:
            m.graph.output.append(onnx.ValueInfoProto(name=t))
    sess = _session(m.SerializeToString(), threads)
    del m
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

    inferred = onnx.shape_inference.infer_shapes(model)
    chans, spatial = {}, {}
    for vi in list(inferred.graph.value_info) + list(inferred.graph.input):
        dims = vi.type.tensor_type.shape.dim
        if len(dims) == 4 and dims[1].dim_value:
            chans[vi.name] = dims[1].dim_value
            spatial[vi.name] = (dims[2].dim_value, dims[3].dim_value)
    inits = {i.name: i for i in model.graph.initializer}
    consumers: dict[str, list] = {}
    for n in model.graph.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
    done = 0
    nodes = list(model.graph.node)
    for conv in nodes:
        if conv.op_type != "Conv" or not conv.name.endswith("/convA/Conv") or len(conv.input) != 3:
            continue
        cat = next((n for n in nodes if n.op_type == "Concat" and n.output[0] == conv.input[0]), None)
        if cat is None or len(cat.input) != 2 or len(consumers.get(cat.output[0], [])) != 1:
            continue
        up, skip = cat.input
        if skip not in chans:  # (the Resize output's shape is not inferred; the skip's is)
            continue
        w = numpy_helper.to_array(inits[conv.input[1]])
        c_up = w.shape[1] - chans[skip]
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
        hs, ws = spatial[skip]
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
