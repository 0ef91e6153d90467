#!/usr/bin/env python3
"""Writes models/prior/model.onnx: UDepth's domain-projection prior as an ONNX graph.

The graph has exactly the UDepth contract (SPEC section 2), so the ONNX Runtime path of the
service is exercised with no network weights:

    input  `input`  [N, 3, 480, 640] float32, RMI (channel 0 = R, 1 = M = max(G, B), 2 = I)
    output `output` [N, 1, 240, 320] float32

    d = 0.46353632 + 0.49598983 * R - 0.38875134 * M     (at 480x640)
    output = 2x2 average pooling of d (what bilinear resizing at half-pixel centres gives
             for a factor of 2)

The batch dimension is symbolic (`N`), so the engine may batch requests. IR version 10 and
opset 17 keep it loadable by ONNX Runtime 1.31.

Usage:  python tools/make_prior_onnx.py [OUT]   (default: models/prior/model.onnx)
Needs:  pip install -r tools/requirements-prior.txt   (in a venv outside the repository)
"""

import os
import sys

import onnx
from onnx import TensorProto, helper

# UDepth's domain projection coefficients (SPEC section 2).
BIAS = 0.46353632
COEF_R = 0.49598983
COEF_M = 0.38875134

HEIGHT, WIDTH = 480, 640


def scalar(name: str, value: float) -> onnx.TensorProto:
    return helper.make_tensor(name, TensorProto.FLOAT, [], [value])


def ints(name: str, values: list[int]) -> onnx.TensorProto:
    return helper.make_tensor(name, TensorProto.INT64, [len(values)], values)


def build() -> onnx.ModelProto:
    initializers = [
        scalar("bias", BIAS),
        scalar("coef_r", COEF_R),
        scalar("coef_m", COEF_M),
        ints("r_start", [0]),
        ints("r_end", [1]),
        ints("m_start", [1]),
        ints("m_end", [2]),
        ints("channel_axis", [1]),
    ]
    nodes = [
        # Channels 0 (R) and 1 (M) as [N, 1, H, W]; I is not used by the prior.
        helper.make_node("Slice", ["input", "r_start", "r_end", "channel_axis"], ["r"], name="take_r"),
        helper.make_node("Slice", ["input", "m_start", "m_end", "channel_axis"], ["m"], name="take_m"),
        # Same evaluation order as the formula: (bias + coef_r*R) - coef_m*M.
        helper.make_node("Mul", ["r", "coef_r"], ["r_term"], name="scale_r"),
        helper.make_node("Mul", ["m", "coef_m"], ["m_term"], name="scale_m"),
        helper.make_node("Add", ["r_term", "bias"], ["with_bias"], name="add_bias"),
        helper.make_node("Sub", ["with_bias", "m_term"], ["prior"], name="prior_full"),
        helper.make_node(
            "AveragePool",
            ["prior"],
            ["output"],
            name="average_2x2",
            kernel_shape=[2, 2],
            strides=[2, 2],
        ),
    ]
    graph = helper.make_graph(
        nodes,
        "udepth_domain_projection_prior",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["N", 3, HEIGHT, WIDTH])],
        [helper.make_tensor_value_info("output", TensorProto.FLOAT, ["N", 1, HEIGHT // 2, WIDTH // 2])],
        initializer=initializers,
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", 17)],
        producer_name="aquadepth tools/make_prior_onnx.py",
        doc_string="UDepth domain-projection prior at 480x640, 2x2 average-pooled to 240x320.",
    )
    model.ir_version = 10
    onnx.checker.check_model(model, full_check=True)
    return model


def main() -> None:
    here = os.path.dirname(os.path.abspath(__file__))
    out = sys.argv[1] if len(sys.argv) > 1 else os.path.join(here, "..", "models", "prior", "model.onnx")
    model = build()
    onnx.save(model, out)
    print(f"wrote {os.path.normpath(out)} ({os.path.getsize(out)} bytes)")


if __name__ == "__main__":
    main()
