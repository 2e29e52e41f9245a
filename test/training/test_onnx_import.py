"""Rebuilding a checkpoint from an exported model: exact in eval mode, train-mode BN as the original's,
and a run that fine-tunes from it (the way a fresh machine continues the shipped model's training chain)."""

import json
import os

import onnx
import pytest
import torch

from test.training.test_train_e2e import make_fake_cache
from training.checkpoint import load_checkpoint, make_checkpoint
from training.encoder import Lite0Config, Lite0StarMap
from training.export import export_config, export_onnx, set_metadata, spec_for_checkpoint
from training.hourglass import HourglassConfig, StackedHourglass
from training.model import freeze_bn_statistics
from training.onnx_import import import_model
from training.onnx_import import main as import_main
from training.presets import get_preset
from training.train import main as train_main

LITE0 = Lite0Config(input_size=64, output_size=16, pretrained=False)
HOURGLASS = HourglassConfig(num_stacks=1, features=16, modules_per_level=1, depth=2, input_size=64, output_size=16)


def _trained_like(model: torch.nn.Module, seed: int) -> torch.nn.Module:
    """Random BN statistics and affines, as a trained network has (default ones would hide a wrong fold)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                n = module.num_features
                module.running_mean.copy_(torch.rand(n, generator=gen) - 0.5)
                module.running_var.copy_(torch.rand(n, generator=gen) + 0.5)
                module.weight.copy_(torch.randn(n, generator=gen))  # negative gammas too
                module.bias.copy_(torch.randn(n, generator=gen) * 0.3)
    return model.eval()


def _export(model: torch.nn.Module, path: str, train_config: dict | None = None) -> None:
    checkpoint = make_checkpoint(model, None, {"step": 7, "stage": 3, "elapsed_s": 12.5},
                                 train_config or {"command": "python -m training.train ..."}, {"starmap": 1.0},
                                 {"acc_pi6": 0.5})
    export_onnx(model, path, spec_for_checkpoint(checkpoint))


def _images(n: int = 12, seed: int = 1) -> torch.Tensor:
    return torch.randn(n, 3, 64, 64, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("network", ["lite0", "hourglass"])
def test_rebuilt_network_matches_the_file_in_eval_mode(tmp_path, network):
    torch.manual_seed(0)
    original = _trained_like(Lite0StarMap(LITE0) if network == "lite0" else StackedHourglass(HOURGLASS), 3)
    path = str(tmp_path / "m.onnx")
    _export(original, path)
    rebuilt, config = import_model(path, _images())
    x = _images(4, seed=9)  # not the calibration images
    with torch.no_grad():
        assert torch.allclose(rebuilt(x)[-1], original(x)[-1], atol=1e-4)
    assert config["progress"]["step"] == 7 and config["metrics"] == {"acc_pi6": 0.5}


def test_train_mode_normalises_as_the_original(tmp_path):
    """Fine-tuning runs in train mode, where BN normalises by the batch: an original whose running statistics
    are those of the data and its rebuilt network must then give the same output on a new batch of that data
    (the rebuilt BN affines carry the folded scale and shift)."""
    torch.manual_seed(0)
    original = _trained_like(Lite0StarMap(LITE0), 4)
    data, batch = _images(64, seed=5), _images(16, seed=6)
    with torch.no_grad():  # running statistics := those of the data, layer by layer (a cumulative average)
        for module in original.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.reset_running_stats()
                module.momentum = None
        original.train()(data)
    path = str(tmp_path / "m.onnx")
    _export(original.eval(), path)
    rebuilt, _ = import_model(path, data)
    with torch.no_grad():
        on_data = [float((rebuilt.train()(data)[-1] - original.train()(data)[-1]).abs().max()),
                   float(original.train()(data)[-1].abs().max())]
        expected = original.train()(batch)[-1]
        trained = float((rebuilt.train()(batch)[-1] - expected).abs().max())
        frozen = float((rebuilt.eval()(batch)[-1] - expected).abs().max())
    assert on_data[1] > 0.01 and on_data[0] < 0.05 * on_data[1]
    # a new batch: BN normalises by it in both, as it must (the scale of each folded convolution's output is lost
    # in the fold, so eps weighs a little differently: close, not equal)
    assert trained < 0.5 * frozen


def test_a_file_of_another_network_is_refused(tmp_path):
    torch.manual_seed(0)
    path = str(tmp_path / "m.onnx")
    _export(_trained_like(Lite0StarMap(LITE0), 1), path)
    other = {**json.loads(dict((p.key, p.value) for p in onnx.load(path).metadata_props)["starmap.config"])}
    other["model_config"] = {**other["model_config"], "decoder_widths": [64, 32, 32]}
    set_metadata(path, {"starmap.config": json.dumps(other)})
    with pytest.raises(ValueError, match="not exported from this network"):
        import_model(path, _images())


def test_cli_reports_a_file_without_metadata(tmp_path, capsys):
    path = str(tmp_path / "plain.onnx")
    model = torch.nn.Conv2d(3, 5, 1)
    torch.onnx.export(model, (torch.zeros(1, 3, 8, 8),), path, dynamo=False)
    with pytest.raises(SystemExit, match="no starmap.config metadata"):
        import_main(["--model", path, "--data", str(tmp_path), "--out", str(tmp_path / "x.pt")])


def test_an_onnx_file_given_as_a_checkpoint_names_the_importer(tmp_path):
    path = str(tmp_path / "shipped.onnx")
    _export(_trained_like(StackedHourglass(HOURGLASS), 0), path)
    with pytest.raises(ValueError, match="python -m training.onnx_import --model"):
        load_checkpoint(path)


def test_imported_checkpoint_starts_a_fine_tuning_run(tmp_path):
    cache = make_fake_cache(str(tmp_path / "cache"), {"train": 12, "val": 6}, size=96)
    torch.manual_seed(0)
    original = _trained_like(StackedHourglass(get_preset("tiny")), 2)
    path = str(tmp_path / "shipped.onnx")
    _export(original, path, {"command": "python -m training.train --preset tiny", "init_from": "runs/a/last.pt"})
    out = str(tmp_path / "parent" / "last.pt")
    import_main(["--model", path, "--data", cache, "--samples", "6", "--out", out])
    checkpoint = load_checkpoint(out)
    assert checkpoint["model_config"] == export_config({"model_config": original.config.to_dict()})["model_config"]
    assert checkpoint["progress"]["step"] == 7 and checkpoint["train_config"]["init_from"] == "runs/a/last.pt"
    run = str(tmp_path / "child")
    train_main(["--data", cache, "--out", run, "--preset", "tiny", "--stage-steps", "0,0,2", "--batch-size", "4",
                "--workers", "0", "--val-every", "0", "--val-samples", "4", "--no-progress", "--init-from", out,
                "--start-stage", "3"])
    assert load_checkpoint(os.path.join(run, "last.pt"))["progress"]["step"] == 2


def test_frozen_bn_statistics_make_train_mode_the_exported_function(tmp_path):
    """--freeze-bn: a rebuilt network trains from exactly the file's function (train mode == eval mode), and its
    BN statistics do not move under a training forward pass; the affine parameters still get gradients."""
    torch.manual_seed(0)
    path = str(tmp_path / "m.onnx")
    _export(_trained_like(Lite0StarMap(LITE0), 4), path)
    rebuilt, _ = import_model(path, _images())
    assert freeze_bn_statistics(rebuilt) > 0
    x = _images(4, seed=9)
    with torch.no_grad():
        expected = rebuilt.eval()(x)[-1]
    bn = next(m for m in rebuilt.modules() if isinstance(m, torch.nn.BatchNorm2d))
    before = bn.running_mean.clone()
    out = rebuilt.train()(x)[-1]
    assert torch.allclose(out, expected, atol=1e-6) and torch.equal(bn.running_mean, before)
    out.sum().backward()
    assert bn.weight.grad is not None and float(bn.weight.grad.abs().sum()) > 0


def test_a_reference_weight_restores_each_channels_scale():
    """W' = (gamma / sigma) W per output channel: with W's norms known (the pretrained encoder's), the divisor
    is that factor, so the rebuilt convolution is W again (up to sign); without one, the output's std."""
    from training.onnx_import import FoldedConv, channel_scales

    torch.manual_seed(0)
    original = torch.randn(6, 3, 3, 3)
    factor = torch.tensor([0.5, 2.0, -1.5, 3.0, 0.1, 1.0])
    conv = torch.nn.Conv2d(3, 6, 3, bias=False)
    with torch.no_grad():
        conv.weight.copy_(original * factor.view(-1, 1, 1, 1))
    entry = FoldedConv("layer", conv, torch.nn.BatchNorm2d(6))
    var = torch.full((6,), 4.0, dtype=torch.float64)
    scales = channel_scales(entry, var, {"layer.weight": original})
    assert torch.allclose(scales, factor.abs().double(), atol=1e-6)
    assert torch.allclose(channel_scales(entry, var, {}), torch.full((6,), 2.0, dtype=torch.float64))
    assert torch.allclose(channel_scales(entry, var, {"layer.weight": original[:, :2]}), torch.full((6,), 2.0,
                                                                                                    dtype=torch.float64))
