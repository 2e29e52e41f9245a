"""Masked L2 terms, the curriculum's stage terms and zeroing of newly supervised channels."""

import pytest
import torch

from training.hourglass import HourglassConfig, StackedHourglass
from training.losses import LossConfig, new_channels, starmap_loss, zero_output_channels


def _batch(n=2, g=8):
    target = torch.zeros(n, 5, g, g)
    mask = torch.zeros(n, 5, g, g)
    target[:, 0, 3, 4] = 1.0
    target[:, 1:, 3, 4] = torch.tensor([0.2, -0.1, 0.3, 0.05])
    mask[:, 1:, 3, 4] = 1.0
    return target, mask


def test_terms_are_exact_on_a_hand_made_example():
    target, mask = _batch()
    output = target.clone()
    output[:, 0] += 0.5  # every starmap pixel off by 0.5
    output[:, 1:4, 3, 4] += 0.1  # canview off by 0.1 at the keypoint
    output[:, 1:4, 0, 0] += 100.0  # unmasked canview error must not count
    output[:, 4, 3, 4] -= 0.2
    terms = starmap_loss([output, output], target, mask, stage=3)
    # Two stacks: each term is summed over both.
    assert terms["starmap"].item() == pytest.approx(2 * 0.25)
    assert terms["canview"].item() == pytest.approx(2 * 0.01)
    assert terms["depth"].item() == pytest.approx(2 * 0.04)
    assert terms["total"].item() == pytest.approx(2 * (0.25 + 0.01 + 0.04))


def test_stage_decides_which_terms_enter_total_and_weights_apply():
    target, mask = _batch()
    output = target + 0.1
    config = LossConfig(starmap_weight=2.0, canview_weight=3.0, depth_weight=5.0)
    t = {s: starmap_loss([output], target, mask, stage=s, config=config) for s in (1, 2, 3)}
    s, c, d = (t[3][k].item() for k in ("starmap", "canview", "depth"))
    assert t[1]["total"].item() == pytest.approx(2 * s)
    assert t[2]["total"].item() == pytest.approx(2 * s + 3 * c)
    assert t[3]["total"].item() == pytest.approx(2 * s + 3 * c + 5 * d)
    with pytest.raises(ValueError, match="stage"):
        starmap_loss([output], target, mask, stage=4)


def test_gradient_only_reaches_enabled_channels():
    target, mask = _batch()
    output = (target + 0.3).requires_grad_(True)
    starmap_loss([output], target, mask, stage=1)["total"].backward()
    assert output.grad[:, 0].abs().sum() > 0
    assert output.grad[:, 1:].abs().sum() == 0


def test_empty_mask_gives_zero_not_nan_and_bad_shapes_raise():
    target, mask = _batch()
    terms = starmap_loss([target + 1.0], target, torch.zeros_like(mask), stage=3)
    assert terms["canview"].item() == 0.0 and terms["depth"].item() == 0.0
    with pytest.raises(ValueError, match="same size"):
        starmap_loss([torch.zeros(2, 5, 4, 4)], target, mask, stage=1)
    with pytest.raises(ValueError, match="non-negative"):
        LossConfig(depth_weight=-1.0)


def test_new_channels_are_zeroed_in_every_head():
    assert new_channels(1, 2) == (1, 2, 3)
    assert new_channels(2, 3) == (4,)
    assert new_channels(3, 3) == ()
    config = HourglassConfig(num_stacks=2, features=16, modules_per_level=1, depth=2, input_size=64, output_size=16)
    model = StackedHourglass(config)
    before = [head.weight.detach().clone() for head in model.heads]
    zero_output_channels(model.heads, new_channels(1, 2))
    for head, old in zip(model.heads, before):
        assert torch.all(head.weight[1:4] == 0) and torch.all(head.bias[1:4] == 0)
        assert torch.equal(head.weight[0], old[0]) and torch.equal(head.weight[4], old[4])
    model.eval()
    with torch.no_grad():
        out = model(torch.randn(2, 3, 64, 64))
    for o in out:
        assert torch.all(o[:, 1:4] == 0) and o[:, 4].abs().sum() > 0
