"""A tiny ONNX model with the StarMap interface, for soak runs where no trained model is shipped.

The graph average-pools the normalised crop (N, 3, S, S) to the output grid and mixes the three colour
channels per cell (1x1 convolution) into the five StarMap channels: starmap = pooled red, canview = the three
colours scaled, depth = green - blue. Bright red squares in an image (``node_driver.blob_image``) therefore
become keypoint peaks, and the node does the full work of a real model (crops, decoding, a viewpoint) at a
fraction of the cost. Built with the ``onnx`` helper API (``onnx`` comes with the dev extras).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from starmap_ros.model_spec import INPUT_NAME, OUTPUT_NAME, ModelSpec

MIX_WEIGHTS = np.array(
    [[0.5, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.2], [0.0, 0.1, -0.1]], dtype=np.float32
)
#: one category, "box", whose keypoints are the corners of the canonical cube
BOX_TEMPLATES = {
    "categories": {
        "box": {
            "names": [f"corner_{i}" for i in range(8)],
            "points": [[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)],
        }
    }
}


def write_tiny_model(path, input_size: int = 64, output_size: int = 16) -> Path:
    """Write the pooled model (dynamic batch) with ModelSpec metadata to ``path``; returns the path."""
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ImportError as error:
        raise RuntimeError(
            "writing the tiny soak model needs the onnx package (pip install onnx, or "
            "install the dev extras), or pass an exported model with --model"
        ) from error
    if input_size <= 0 or output_size <= 0 or input_size % output_size:
        raise ValueError(f"input_size {input_size} must be a positive multiple of output_size {output_size}")
    stride = input_size // output_size
    nodes = [
        helper.make_node(
            "AveragePool", [INPUT_NAME], ["pooled"], kernel_shape=[stride, stride], strides=[stride, stride]
        ),
        helper.make_node("Conv", ["pooled", "mix_w", "mix_b"], [OUTPUT_NAME], kernel_shape=[1, 1]),
    ]
    initializers = [
        numpy_helper.from_array(MIX_WEIGHTS.reshape(5, 3, 1, 1), "mix_w"),
        numpy_helper.from_array(np.zeros(5, np.float32), "mix_b"),
    ]
    tensor = helper.make_tensor_value_info
    graph = helper.make_graph(
        nodes,
        "starmap_soak_tiny",
        [tensor(INPUT_NAME, TensorProto.FLOAT, ["N", 3, input_size, input_size])],
        [tensor(OUTPUT_NAME, TensorProto.FLOAT, ["N", 5, output_size, output_size])],
        initializer=initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    spec = ModelSpec(
        input_size=input_size,
        output_size=output_size,
        config_json=json.dumps({"preset": "soak-tiny"}),
        templates_json=json.dumps(BOX_TEMPLATES),
    )
    helper.set_model_props(model, spec.to_metadata())
    onnx.checker.check_model(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path
