"""Shapes, parameter and FLOP counts of the stacked Hourglass presets."""

import pytest
import torch

from starmap_ros.runtime.model_spec import CHANNELS
from training.hourglass import LastStack, StackedHourglass, count_flops, count_parameters
from training.presets import PRESETS, ModelConfig, get_preset


def test_tiny_forward_returns_one_output_per_stack():
    config = ModelConfig(num_stacks=2, features=16, modules_per_level=1, depth=2, input_size=64, output_size=16)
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
    params = {name: count_parameters(StackedHourglass(c)) for name, c in PRESETS.items()}
    assert params["tiny"] < params["cpu_small"] < params["cpu_medium"] < params["paper"]
    for config in PRESETS.values():
        assert config.input_size == 4 * config.output_size


def test_config_rejects_bad_sizes_and_round_trips():
    with pytest.raises(ValueError, match="4 x output_size"):
        ModelConfig(input_size=128, output_size=64)
    with pytest.raises(ValueError, match="2\\*\\*depth"):
        ModelConfig(depth=5, input_size=64, output_size=16)
    with pytest.raises(ValueError, match="unknown model preset"):
        get_preset("huge")
    config = get_preset("cpu_small")
    assert ModelConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="unknown keys"):
        ModelConfig.from_dict({**config.to_dict(), "width": 3})
