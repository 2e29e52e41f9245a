"""ONNX export parity and metadata, and static INT8 quantisation that the runtime session and evaluation load."""

import json
import os

import numpy as np
import onnx
import pytest
import torch

from starmap_ros.runtime.model_spec import INPUT_NAME, OUTPUT_NAME, ModelSpec
from starmap_ros.runtime.session import StarMapSession
from test.training.test_train_e2e import make_fake_cache
from training.checkpoint import make_checkpoint
from training.evaluate import main as evaluate_main
from training.export import export_config, export_onnx, parity, read_metadata, spec_for_checkpoint
from training.hourglass import HourglassConfig, StackedHourglass
from training.model import spec_for
from training.quantize import CropCalibrationReader, output_conv_nodes, quantize_model, sample_calibration_records

CONFIG = HourglassConfig(num_stacks=2, features=16, modules_per_level=1, depth=2, input_size=64, output_size=16)
TEMPLATES = {"categories": {"box": {"names": ["a", "b", "c"], "points": [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]]}}}


def _random_model(seed: int = 0) -> StackedHourglass:
    torch.manual_seed(seed)
    model = StackedHourglass(CONFIG)
    # Non-trivial batch-norm statistics, so eval mode differs visibly from train mode.
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
    return model


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("export") / "model.onnx")
    model = _random_model()
    model.train()  # the exporter must switch to eval itself and restore the mode afterwards
    export_onnx(model, path, spec_for(CONFIG, {"note": "test"}, TEMPLATES))
    assert model.training
    return model, path


def test_parity_at_untraced_batch_sizes(exported):
    model, path = exported
    assert parity(model, path, batch_sizes=(1, 3, 5)) <= 1e-4


def test_interface_and_metadata(exported):
    _, path = exported
    proto = onnx.load(path)
    assert proto.opset_import[0].version >= 17
    assert [i.name for i in proto.graph.input] == [INPUT_NAME]
    assert [o.name for o in proto.graph.output] == [OUTPUT_NAME]
    assert proto.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"
    spec = ModelSpec.from_metadata(read_metadata(path))
    assert (spec.input_size, spec.output_size) == (64, 16)
    assert spec.config() == {"note": "test"} and "box" in spec.templates()["categories"]
    session = StarMapSession(path, threads=1)
    out = session.run(np.zeros((2, 3, 64, 64), np.float32))
    assert out.shape == (2, 5, 16, 16)


def test_spec_for_checkpoint_reads_the_checkpoint():
    model = _random_model()
    checkpoint = make_checkpoint(model, None, {"step": 7, "stage": 3}, {"data": "cache", "preset": "x"},
                                 {"depth_weight": 0.5}, {"acc_pi6": 0.25})
    spec = spec_for_checkpoint(checkpoint)
    assert (spec.input_size, spec.output_size) == (CONFIG.input_size, CONFIG.output_size)
    assert spec.config() == export_config(checkpoint)
    assert spec.config()["model_config"] == CONFIG.to_dict() and spec.config()["progress"]["step"] == 7
    assert spec.templates() == {"categories": {}}
    assert spec_for_checkpoint(checkpoint, TEMPLATES).templates() == TEMPLATES


def test_opset_below_17_is_refused(tmp_path):
    model = _random_model()
    with pytest.raises(ValueError, match="opset"):
        export_onnx(model, str(tmp_path / "m.onnx"), spec_for(CONFIG, {}, TEMPLATES), opset=13)


def test_static_int8_keeps_heads_float_and_evaluates(exported, tmp_path):
    model, path = exported
    cache = make_fake_cache(str(tmp_path / "cache"), {"train": 12, "test": 6})
    spec = ModelSpec.from_metadata(read_metadata(path))
    records = sample_calibration_records(cache, 8, seed=0)
    reader = CropCalibrationReader(records, cache, spec, INPUT_NAME, batch_size=4)
    out = str(tmp_path / "model_int8.onnx")
    kept = quantize_model(path, out, reader)
    assert len(kept) == CONFIG.num_stacks
    proto = onnx.load(out)
    ops = {n.op_type for n in proto.graph.node}
    assert "QuantizeLinear" in ops and "DequantizeLinear" in ops
    produced_by = {o: n for n in proto.graph.node for o in n.output}
    for node in proto.graph.node:
        if node.name in kept:  # the head's weight is a float initializer, not a dequantised tensor
            assert node.op_type == "Conv" and node.input[1] not in produced_by
    assert output_conv_nodes(proto) == kept
    metadata = read_metadata(out)
    assert json.loads(metadata["starmap.quantization"])["per_channel"] is True
    assert ModelSpec.from_metadata(metadata).templates() == TEMPLATES
    x = np.random.default_rng(1).standard_normal((3, 3, 64, 64)).astype(np.float32)
    fp32, int8 = StarMapSession(path, threads=1).run(x), StarMapSession(out, threads=1).run(x)
    assert int8.shape == fp32.shape and np.all(np.isfinite(int8))
    assert np.abs(int8 - fp32).max() < 0.5 * np.abs(fp32).max() + 1e-3  # approximate, not garbage
    report = evaluate_main(["--model", out, "--data", cache, "--split", "test", "--out", str(tmp_path / "r"),
                            "--no-progress", "--latency-runs", "0"])
    assert report["splits"]["test"]["n"] == 6 and os.path.isfile(tmp_path / "r" / "report.md")
