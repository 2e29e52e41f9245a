"""A tiny ONNX model with the StarMap interface, for soak runs where no trained model is shipped.

The graph average-pools the normalised crop (N, 3, S, S) to the output grid and mixes the three colour
channels per cell (1x1 convolution) into the five StarMap channels: starmap = pooled red, canview = the three
colours scaled, depth = green - blue. Bright red squares in an image (``node_driver.blob_image``) therefore
become keypoint peaks, and the node does the full work of a real model (crops, decoding, a viewpoint) at a
fraction of the cost. Built with the ``onnx`` helper API (``onnx`` comes with the dev extras). The tests'
model builders (``test/runtime/tiny_model.py``) use the same ``pooled_model`` / ``finish_model`` / ``save_model``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from starmap_ros.runtime.model_spec import INPUT_NAME, OUTPUT_NAME, ModelSpec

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


def _onnx():
    try:
        import onnx
        from onnx import helper
    except ImportError as error:
        raise RuntimeError(
            "writing the tiny soak model needs the onnx package (pip install onnx, or "
            "install the dev extras), or pass an exported model with --model"
        ) from error
    return onnx, helper


def pooled_model(input_size: int = 64, output_size: int = 16, weights=None, bias=None, batch="N",
                 input_name: str = INPUT_NAME, output_name: str = OUTPUT_NAME, metadata: dict | None = None):
    """The pooled-1x1 graph as an ``onnx.ModelProto`` (opset 17), checked, with ``metadata`` as its props.

    weights (5, 3) and bias (5,) mix the pooled colours (default ``MIX_WEIGHTS``, zero bias); batch "N"
    (dynamic) or an int. Other tensor names or metadata let tests build models the loader must refuse.
    """
    _, helper = _onnx()
    from onnx import TensorProto, numpy_helper

    if input_size <= 0 or output_size <= 0 or input_size % output_size:
        raise ValueError(f"input_size {input_size} must be a positive multiple of output_size {output_size}")
    stride = input_size // output_size
    w = np.asarray(MIX_WEIGHTS if weights is None else weights, dtype=np.float32).reshape(5, 3, 1, 1)
    b = np.zeros(5, np.float32) if bias is None else np.asarray(bias, dtype=np.float32).reshape(5)
    nodes = [
        helper.make_node(
            "AveragePool", [input_name], ["pooled"], kernel_shape=[stride, stride], strides=[stride, stride]
        ),
        helper.make_node("Conv", ["pooled", "mix_w", "mix_b"], [output_name], kernel_shape=[1, 1]),
    ]
    tensor = helper.make_tensor_value_info
    graph = helper.make_graph(
        nodes,
        "starmap_tiny",
        [tensor(input_name, TensorProto.FLOAT, [batch, 3, input_size, input_size])],
        [tensor(output_name, TensorProto.FLOAT, [batch, 5, output_size, output_size])],
        initializer=[numpy_helper.from_array(w, "mix_w"), numpy_helper.from_array(b, "mix_b")],
    )
    return finish_model(graph, metadata)


def finish_model(graph, metadata: dict | None = None):
    """An opset-17, IR-8 ``ModelProto`` of ``graph`` with ``metadata`` as its props, checked by onnx."""
    onnx, helper = _onnx()
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    helper.set_model_props(model, dict(metadata or {}))
    onnx.checker.check_model(model)
    return model


def save_model(model, path) -> Path:
    """Write ``model`` to ``path`` (parent folders created); returns the path."""
    onnx, _ = _onnx()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


def write_tiny_model(path, input_size: int = 64, output_size: int = 16) -> Path:
    """Write the pooled model (dynamic batch) with ModelSpec metadata to ``path``; returns the path."""
    spec = ModelSpec.for_model(input_size, output_size, config={"preset": "soak-tiny"}, templates=BOX_TEMPLATES)
    return save_model(pooled_model(input_size, output_size, metadata=spec.to_metadata()), path)
