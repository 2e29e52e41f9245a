"""Channel errors at the ground-truth keypoint cells: what the cells are, and RMSE/correlation on known data."""

import numpy as np
import pytest

from training.channel_errors import CHANNEL_NAMES, channel_error_summary, channel_samples
from training.targets import TargetConfig, render_targets


def _target(rng: np.random.Generator, depth_valid: bool = True):
    xy = rng.uniform(8, 56, size=(6, 2))
    canview = rng.uniform(-0.5, 0.5, size=(6, 3))
    depth = rng.uniform(-0.3, 0.3, size=6)
    config = TargetConfig(input_size=64, output_size=16, sigma=1.0, crop_scale=1.5)
    return render_targets(xy, np.ones(6, bool), canview, depth, config, depth_valid=depth_valid)


def test_samples_are_the_written_cells():
    target, mask = _target(np.random.default_rng(0))
    samples = channel_samples(target, target, mask)
    gt = np.asarray(samples["gt"])
    assert gt.shape == (int(mask[1].sum()), 4)
    # Every sampled row is a keypoint's written values; nothing from the empty cells.
    written = {tuple(np.round(target[1:5, r, c].astype(np.float64), 5)) for r, c in zip(*np.nonzero(mask[1]))}
    assert {tuple(np.round(row, 5)) for row in gt} == written and len(written) == len(gt)
    _, no_depth_mask = _target(np.random.default_rng(0), depth_valid=False)
    assert np.all(np.isnan(np.asarray(channel_samples(target, target, no_depth_mask)["gt"])[:, 3]))


def test_summary_tells_a_learned_channel_from_an_unlearned_one():
    rng = np.random.default_rng(1)
    objects = []
    for _ in range(40):
        target, mask = _target(rng)
        output = target.copy()
        output[1] = 0.0  # canview x not learned: always the mean
        output[3] += 0.05 * mask[3]  # canview z learned, with a constant offset
        objects.append({"channels": channel_samples(output, target, mask)})
    summary = channel_error_summary(objects)
    assert tuple(summary) == CHANNEL_NAMES
    x, y, z = summary["canview_x"], summary["canview_y"], summary["canview_z"]
    assert np.isnan(x["correlation"]) and x["rmse"] == pytest.approx(np.sqrt(x["gt_std"] ** 2 + 0.0), rel=0.2)
    assert y["rmse"] == pytest.approx(0.0, abs=1e-6) and y["correlation"] == pytest.approx(1.0)
    assert z["rmse"] == pytest.approx(0.05, abs=1e-6) and z["correlation"] == pytest.approx(1.0)
    assert summary["depth"]["n"] == sum(len(o["channels"]["gt"]) for o in objects)


def test_empty_split_gives_nan_not_an_error():
    summary = channel_error_summary([])
    assert all(m["n"] == 0 and np.isnan(m["rmse"]) for m in summary.values())
