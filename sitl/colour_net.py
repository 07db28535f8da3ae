"""A tiny ONNX model with fixed weights that scores hi-vis orange: what the ONNX detector's tests
and benchmark run, built here with the ``onnx`` helper API, so nothing is downloaded.

Per pixel (RGB in 0..1): ``orange = relu(r − 2b − 0.5)`` is high for red-orange and nothing for
greens, blues, greys and the magentas; ``yellow = relu(g − 0.7)`` vetoes yellows; the score is
``sigmoid(20 orange − 20 yellow − 4)``, smoothed over 3×3 pixels. Two convolutions, 13 weights:
not a learned model, but a real ONNX graph that OpenCV's DNN module loads and runs on frames.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_colour_net(path: str | Path) -> Path:
    """The model, written to ``path``."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    w1 = np.array([[1.0, 0.0, -2.0], [0.0, 1.0, 0.0]], np.float32).reshape(2, 3, 1, 1)
    b1 = np.array([-0.5, -0.7], np.float32)
    w2 = np.zeros((1, 2, 3, 3), np.float32)
    w2[0, 0], w2[0, 1] = 20.0 / 9.0, -20.0 / 9.0  # the 3×3 mean of 20 orange − 20 yellow
    b2 = np.array([-4.0], np.float32)
    nodes = [
        helper.make_node("Conv", ["image", "w1", "b1"], ["channels"]),
        helper.make_node("Relu", ["channels"], ["features"]),
        helper.make_node("Conv", ["features", "w2", "b2"], ["logit"], pads=[1, 1, 1, 1]),
        helper.make_node("Sigmoid", ["logit"], ["score"]),
    ]
    graph = helper.make_graph(
        nodes, "hivis_orange",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, None, None])],
        [helper.make_tensor_value_info("score", TensorProto.FLOAT, [1, 1, None, None])],
        initializer=[numpy_helper.from_array(a, n) for a, n in ((w1, "w1"), (b1, "b1"), (w2, "w2"), (b2, "b2"))],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8  # what OpenCV's importer reads
    onnx.checker.check_model(model)
    path = Path(path)
    onnx.save(model, str(path))
    return path
