"""StarMapSession: loading checks, batched runs against the tiny model's numpy reference, timing."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from starmap_ros.runtime.model_spec import ModelSpec
from starmap_ros.runtime.session import ModelLoadError, StarMapSession
from test.runtime.tiny_model import build_conv_model, build_tiny_model, tiny_model_reference


@pytest.fixture(scope="module")
def tiny_path(tmp_path_factory):
    return build_tiny_model(tmp_path_factory.mktemp("model") / "tiny.onnx", input_size=32, output_size=8)


def _random_batch(n: int, size: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((n, 3, size, size)).astype(np.float32)


def test_loads_spec_and_runs_batched_like_the_reference(tiny_path):
    session = StarMapSession(tiny_path, threads=1)
    assert session.input_size == 32 and session.output_size == 8
    assert session.fixed_batch is None
    assert "box" in session.spec.templates()["categories"]
    batch = _random_batch(5, 32)
    out = session.run(batch)
    assert out.shape == (5, 5, 8, 8) and out.dtype == np.float32
    np.testing.assert_allclose(out, tiny_model_reference(batch, 8), atol=1e-5)
    timing = session.timing
    assert timing.calls == 1 and timing.last_batch == 5 and timing.last_ms > 0
    session.run(batch[:2])
    assert session.timing.calls == 2 and session.timing.mean_ms > 0


def test_empty_batch_and_bad_shapes(tiny_path):
    session = StarMapSession(tiny_path, threads=1, warmup=False)
    assert session.run(np.zeros((0, 3, 32, 32), np.float32)).shape == (0, 5, 8, 8)
    assert session.timing.calls == 0
    with pytest.raises(ValueError, match=r"\(N, 3, 32, 32\)"):
        session.run(np.zeros((1, 3, 16, 16), np.float32))
    with pytest.raises(ValueError, match="batch must be"):
        session.run(np.zeros((3, 32, 32), np.float32))


def test_float64_input_is_accepted(tiny_path):
    session = StarMapSession(tiny_path, threads=1, warmup=False)
    batch = _random_batch(2, 32).astype(np.float64)
    np.testing.assert_allclose(session.run(batch), tiny_model_reference(batch, 8), atol=1e-5)


def test_fixed_batch_model_is_run_in_padded_chunks(tmp_path):
    path = build_tiny_model(tmp_path / "fixed.onnx", input_size=32, output_size=8, batch=2)
    session = StarMapSession(path, threads=1)
    assert session.fixed_batch == 2
    batch = _random_batch(5, 32, seed=3)
    np.testing.assert_allclose(session.run(batch), tiny_model_reference(batch, 8), atol=1e-5)


def test_missing_file_names_the_parameter(tmp_path):
    with pytest.raises(ModelLoadError, match="not found.*model_path"):
        StarMapSession(tmp_path / "nope.onnx")


def test_not_onnx(tmp_path):
    path = tmp_path / "junk.onnx"
    path.write_bytes(b"this is not a protobuf" * 10)
    with pytest.raises(ModelLoadError, match="could not be loaded as an ONNX model"):
        StarMapSession(path)


def test_missing_metadata(tmp_path):
    path = build_tiny_model(tmp_path / "nometa.onnx", 32, 8, with_metadata=False)
    with pytest.raises(ModelLoadError, match="lacks valid StarMap metadata.*training.export"):
        StarMapSession(path)


def test_wrong_tensor_names(tmp_path):
    path = build_tiny_model(tmp_path / "names.onnx", 32, 8, input_name="input")
    with pytest.raises(ModelLoadError, match="one input named 'image'.*'input'"):
        StarMapSession(path)
    path = build_tiny_model(tmp_path / "outname.onnx", 32, 8, output_name="heatmaps")
    with pytest.raises(ModelLoadError, match="output named 'starmap'"):
        StarMapSession(path)


def test_metadata_disagreeing_with_graph(tmp_path):
    path = build_tiny_model(tmp_path / "meta.onnx", 32, 8, metadata_output_size=16)
    with pytest.raises(ModelLoadError, match="axis 2 is 8, expected 16"):
        StarMapSession(path)


def test_dynamic_spatial_dims_checked_by_warmup(tmp_path):
    # A graph with symbolic spatial dims: only the warm-up run can see that the grid is not the promised one.
    spec = ModelSpec(input_size=32, output_size=16)
    pool = helper.make_node("AveragePool", ["image"], ["pooled"], kernel_shape=[4, 4], strides=[4, 4])
    conv = helper.make_node("Conv", ["pooled", "w"], ["starmap"], kernel_shape=[1, 1])
    w = helper.make_tensor("w", TensorProto.FLOAT, [5, 3, 1, 1], np.ones(15, np.float32).tolist())
    inputs = [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["N", 3, "H", "W"])]
    outputs = [helper.make_tensor_value_info("starmap", TensorProto.FLOAT, ["N", 5, "h", "w"])]
    graph = helper.make_graph([pool, conv], "g", inputs, outputs, initializer=[w])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    helper.set_model_props(model, spec.to_metadata())
    path = tmp_path / "dyn.onnx"
    onnx.save(model, str(path))
    with pytest.raises(ModelLoadError, match="output shape .* differs"):
        StarMapSession(path)


def test_rejects_zero_threads(tiny_path):
    with pytest.raises(ValueError, match="threads"):
        StarMapSession(tiny_path, threads=0)


def test_conv_model_has_the_interface(tmp_path):
    path = build_conv_model(tmp_path / "conv.onnx", input_size=32, output_size=8, width=8, depth=1)
    session = StarMapSession(path, threads=1)
    assert session.run(_random_batch(3, 32)).shape == (3, 5, 8, 8)
