"""Fixtures for the perception tests: a tiny hand-weighted ONNX model of the model contract.

The model average-pools the input per stride, applies a 1x1 convolution whose objectness is
``20 (R - B) - 8`` (orange-yellow pipe paint: about +7, sand and grey padding: negative), a
constant class-0 logit and a box of one stride, and concatenates the levels to
``(1, A, 5 + C)`` exactly as ``usm_autonomy.perception.onnx_detector`` documents.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402


def build_colour_model(
    path: Path,
    input_hw: tuple[int, int] = (320, 320),
    strides: tuple[int, ...] = (16, 32),
    n_classes: int = 3,
    layout: str = "usm-anchor-free-v1",
    box_scale: float = 1.0,
    dynamic_input: bool = False,
    classes_meta: str | None = None,
) -> Path:
    h, w = input_hw
    c_out = 5 + n_classes
    weight = np.zeros((c_out, 3, 1, 1), np.float32)
    bias = np.zeros(c_out, np.float32)
    weight[4, 0, 0, 0], weight[4, 2, 0, 0], bias[4] = 20.0, -20.0, -8.0
    bias[2] = bias[3] = math.log(box_scale)
    bias[5] = 6.0
    bias[6:] = -6.0
    inits = [numpy_helper.from_array(weight, "W"), numpy_helper.from_array(bias, "B"),
             numpy_helper.from_array(np.array([1, c_out, -1], np.int64), "shape")]
    nodes, outs = [], []
    for s in strides:
        nodes += [
            helper.make_node("AveragePool", ["images"], [f"p{s}"], kernel_shape=[s, s],
                             strides=[s, s]),
            helper.make_node("Conv", [f"p{s}", "W", "B"], [f"c{s}"]),
            helper.make_node("Reshape", [f"c{s}", "shape"], [f"r{s}"]),
            helper.make_node("Transpose", [f"r{s}"], [f"t{s}"], perm=[0, 2, 1]),
        ]
        outs.append(f"t{s}")
    nodes.append(helper.make_node("Concat", outs, ["pred"], axis=1))
    n_anchor = sum((h // s) * (w // s) for s in strides)
    in_shape: list[int | str] = ["N", 3, "H", "W"] if dynamic_input else [1, 3, h, w]
    graph = helper.make_graph(
        nodes, "colour_head",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, in_shape)],
        [helper.make_tensor_value_info("pred", TensorProto.FLOAT, [1, n_anchor, c_out])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    names = ",".join(["pipe", "junction", "dock", "extra1", "extra2"][:n_classes])
    names = names if classes_meta is None else classes_meta
    for k, v in {"usm_layout": layout, "usm_strides": ",".join(map(str, strides)),
                 "usm_classes": names}.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.checker.check_model(model)
    path.write_bytes(model.SerializeToString())
    return path


@pytest.fixture
def colour_model(tmp_path: Path) -> Path:
    return build_colour_model(tmp_path / "colour.onnx")
