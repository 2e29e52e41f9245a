"""The node's ``precision`` option: which model file fp32 / int8 load, and the errors when one is missing."""

from __future__ import annotations

import pytest

from starmap_ros.ros.parameters import PARAMETERS, NodeSettings, int8_sibling
from test.runtime.tiny_model import build_tiny_model

DOMAIN_ID = 93


def _settings(**changes) -> NodeSettings:
    values = {spec.name: spec.default for spec in PARAMETERS}
    values.update(changes)
    return NodeSettings.from_values(values)


def test_int8_sibling_names_the_quantised_file(tmp_path):
    assert int8_sibling(tmp_path / "starmap_default.onnx") == tmp_path / "starmap_default_int8.onnx"
    assert int8_sibling("models/x.v2.onnx").name == "x.v2_int8.onnx"


def test_model_file_follows_precision(tmp_path):
    fp32 = build_tiny_model(tmp_path / "m.onnx")
    int8 = build_tiny_model(tmp_path / "m_int8.onnx")
    other = build_tiny_model(tmp_path / "elsewhere.onnx")
    assert _settings(model_path=str(fp32)).model_file() == fp32
    assert _settings(model_path=str(fp32), precision="int8").model_file() == int8
    chosen = _settings(model_path=str(fp32), precision="int8", int8_model_path=str(other)).model_file()
    assert chosen == other


def test_missing_int8_model_says_how_to_make_it(tmp_path):
    fp32 = build_tiny_model(tmp_path / "m.onnx")
    with pytest.raises(FileNotFoundError, match="training.quantize") as error:
        _settings(model_path=str(fp32), precision="int8").model_file()
    assert "m_int8.onnx" in str(error.value)


def test_precision_is_validated():
    with pytest.raises(ValueError, match="precision"):
        _settings(precision="fp16")


def test_node_loads_the_int8_model(tmp_path, monkeypatch):
    import rclpy
    from rclpy.parameter import Parameter

    from starmap_ros.ros.node import StarMapNode
    from starmap_ros.ros.node_startup import StartupError

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    fp32 = build_tiny_model(tmp_path / "m.onnx")
    int8 = build_tiny_model(tmp_path / "m_int8.onnx")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    try:
        overrides = [Parameter("model_path", value=str(fp32)), Parameter("precision", value="int8"),
                     Parameter("detections_type", value="none"), Parameter("threads", value=1)]
        node = StarMapNode(context=context, parameter_overrides=overrides)
        try:
            assert node._session.path == int8
            assert node.get_parameter("precision").value == "int8"
        finally:
            node.close()
            node.destroy_node()
        int8.unlink()
        with pytest.raises(StartupError, match="precision = 'int8'.*training.quantize"):
            StarMapNode(context=context, parameter_overrides=overrides)
    finally:
        rclpy.try_shutdown(context=context)
