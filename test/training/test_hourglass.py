"""Shapes, parameter and FLOP counts of the stacked Hourglass presets; configs and the network dispatch."""

import subprocess
import sys

import pytest
import torch

from starmap_ros.runtime.model_spec import CHANNELS
from training.hourglass import HourglassConfig, StackedHourglass
from training.model import LastStack, build_model, config_from_dict, count_flops, count_parameters, spec_for
from training.presets import PRESETS, get_preset


def test_tiny_forward_returns_one_output_per_stack():
    config = HourglassConfig(num_stacks=2, features=16, modules_per_level=1, depth=2, input_size=64, output_size=16)
    model = StackedHourglass(config)
    outputs = model(torch.randn(3, 3, 64, 64))
    assert len(outputs) == 2
    for out in outputs:
        assert out.shape == (3, len(CHANNELS), 16, 16)
    model.eval()
    with torch.no_grad():
        assert torch.equal(LastStack(model)(torch.ones(1, 3, 64, 64)), model(torch.ones(1, 3, 64, 64))[-1])


def test_output_has_no_activation():
    # Canview values are signed: a bounded or rectified output would be a bug.
    torch.manual_seed(0)
    model = StackedHourglass(get_preset("tiny")).eval()
    with torch.no_grad():
        out = model(torch.randn(4, 3, 64, 64))[-1]
    assert out.min() < 0 < out.max()


def test_paper_preset_matches_the_paper_size():
    model = StackedHourglass(get_preset("paper"))
    assert count_parameters(model) == pytest.approx(12.6e6, rel=0.02)
    assert count_flops(model) == pytest.approx(27e9, rel=0.05)


def test_presets_are_valid_and_ordered_by_cost():
    params = {name: count_parameters(StackedHourglass(c)) for name, c in PRESETS.items()
              if isinstance(c, HourglassConfig)}
    assert params["tiny"] < params["cpu_small"] < params["cpu_medium"] < params["paper"]
    for config in PRESETS.values():
        assert config.input_size == 4 * config.output_size


def test_config_rejects_bad_sizes_and_round_trips():
    with pytest.raises(ValueError, match="4 x output_size"):
        HourglassConfig(input_size=128, output_size=64)
    with pytest.raises(ValueError, match="2\\*\\*depth"):
        HourglassConfig(depth=5, input_size=64, output_size=16)
    with pytest.raises(ValueError, match="unknown model preset"):
        get_preset("huge")
    config = get_preset("cpu_small")
    assert HourglassConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="unknown keys"):
        HourglassConfig.from_dict({**config.to_dict(), "width": 3})


def test_model_modules_import_without_a_cycle():
    # The network module knows nothing of presets; presets import the model module (no import cycle).
    code = ("import sys, training.hourglass; assert 'training.presets' not in sys.modules; "
            "import training.model; assert 'training.presets' not in sys.modules; import training.presets")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]


def test_build_model_dispatches_on_the_config_family():
    config = get_preset("tiny")
    model = build_model(config)
    assert isinstance(model, StackedHourglass) and model.config == config
    # A checkpoint's model_config without a network name is an Hourglass config; with one, it must be known.
    assert config_from_dict(config.to_dict()) == config
    assert config_from_dict({**config.to_dict(), "network": "hourglass"}) == config
    with pytest.raises(ValueError, match="unknown network 'encoder'"):
        config_from_dict({**config.to_dict(), "network": "encoder"})
    with pytest.raises(TypeError, match="HourglassConfig"):
        build_model(object.__new__(type("FakeConfig", (), {"network": "hourglass"})))


def test_spec_for_takes_sizes_from_the_config():
    spec = spec_for(get_preset("cpu_small"), {"preset": "cpu_small"})
    assert (spec.input_size, spec.output_size) == (128, 32)
    assert spec.config() == {"preset": "cpu_small"} and spec.templates() == {"categories": {}}
