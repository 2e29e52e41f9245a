"""training.train --init-from at another crop size: the same network's weights load, anything else is refused."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from training.checkpoint import make_checkpoint, save_checkpoint
from training.model import build_model
from training.presets import get_preset
from training.train import load_weights, same_but_size


def _saved(tmp_path, config):
    torch.manual_seed(0)
    model = build_model(config)
    path = str(tmp_path / "parent.pt")
    save_checkpoint(path, make_checkpoint(model, None, {"step": 5}))
    return path, model


def test_a_larger_crop_fine_tunes_from_the_smaller_crops_weights(tmp_path):
    small = get_preset("tiny")
    large = dataclasses.replace(small, input_size=2 * small.input_size, output_size=2 * small.output_size)
    path, parent = _saved(tmp_path, small)
    child = build_model(large)
    load_weights(child, path, "--init-from", large, "large")
    for (name, a), (_, b) in zip(parent.state_dict().items(), child.state_dict().items()):
        assert torch.equal(a, b), name
    with torch.no_grad():
        out = child.eval()(torch.zeros(1, 3, large.input_size, large.input_size))[-1]
    assert out.shape[-1] == large.output_size


def test_resume_and_other_networks_are_refused(tmp_path):
    small = get_preset("tiny")
    large = dataclasses.replace(small, input_size=2 * small.input_size, output_size=2 * small.output_size)
    wider = dataclasses.replace(small, features=2 * small.features)
    path, _ = _saved(tmp_path, small)
    with pytest.raises(ValueError, match="is not preset 'large'"):
        load_weights(build_model(large), path, "--resume", large, "large")  # a resumed run keeps its crop size
    with pytest.raises(ValueError, match="is not preset 'wider'"):
        load_weights(build_model(wider), path, "--init-from", wider, "wider")
    assert same_but_size(get_preset("lite0_128"), get_preset("lite0_192"))
    assert same_but_size(get_preset("lite0_192"), get_preset("lite0_224"))
    assert not same_but_size(get_preset("lite0_128"), get_preset("cpu_small"))
