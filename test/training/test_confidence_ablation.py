"""python -m training.confidence_ablation: candidate confidence features and their AUROC / ECE table."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np

from starmap_ros.core.confidence import FEATURE_NAMES
from starmap_ros.core.geometry import rot_x, rot_z, rotation_error, similarity_transform
from starmap_ros.runtime.package_files import resolve_model_path
from test.training.test_train_e2e import make_fake_cache
from training.calibrate import CalibrationData
from training.confidence_ablation import (
    CANDIDATE_NAMES,
    ablation_rows,
    flip_angle,
    jackknife_angles,
    main,
    refine_angle,
    rotation_sigma,
)


def _points(n=8, seed=0):
    rng = np.random.default_rng(seed)
    canview = rng.uniform(-0.5, 0.5, (n, 3))
    rotation = rot_z(0.7) @ rot_x(-0.4)
    return canview, 0.8 * canview @ rotation.T + np.array([0.5, 0.5, 0.1]), np.ones(n), rotation


def test_exact_points_give_a_still_fit_and_noise_moves_it():
    canview, view, w, _ = _points()
    assert jackknife_angles(canview, view, w)[0] < 1e-6 and rotation_sigma(canview, view, w) < 1e-6
    noisy = view + np.random.default_rng(1).normal(0, 0.02, view.shape)
    largest, mean = jackknife_angles(canview, noisy, w)
    assert largest >= mean > 1e-4
    assert rotation_sigma(canview, view + 2 * (noisy - view), w) > rotation_sigma(canview, noisy, w) > 1e-4


def test_refine_angle_is_zero_on_exact_points_and_grows_with_depth_noise():
    canview, view, w, _ = _points()
    assert refine_angle(canview, view, w) < 1e-8
    noise = np.zeros_like(view)
    noise[:, 2] = np.random.default_rng(2).normal(0, 0.05, len(view))
    assert refine_angle(canview, view + 2 * noise, w) > refine_angle(canview, view + noise, w) > 1e-4


def test_rotation_sigma_predicts_the_spread_of_the_fitted_rotation():
    canview, view, w, rotation = _points(n=10)
    rng = np.random.default_rng(2)
    errors, sigmas = [], []
    for _ in range(300):
        noisy = view + rng.normal(0, 0.01, view.shape)
        _, fitted, _ = similarity_transform(canview, noisy, w)
        errors.append(rotation_error(fitted, rotation))
        sigmas.append(rotation_sigma(canview, noisy, w))
    # the geodesic error's RMS is the three axes' spreads in quadrature, which the first-order sigma estimates
    ratio = math.sqrt(np.mean(np.square(errors))) / np.mean(sigmas)
    assert 0.7 < ratio < 1.4, ratio


def test_flip_angle_reads_both_orientations():
    turned = SimpleNamespace(rotation_optical=rot_z(0.3))
    assert abs(flip_angle(SimpleNamespace(rotation_optical=np.eye(3)), turned) - 0.3) < 1e-9
    assert flip_angle(SimpleNamespace(rotation_optical=np.eye(3)), SimpleNamespace(rotation_optical=None)) == math.pi
    assert math.isnan(flip_angle(SimpleNamespace(rotation_optical=None), turned))


def _synthetic_data(n=1200, seed=0):
    """Base features pure noise; only the candidate flip_angle says whether the error is below 30 degrees."""
    rng = np.random.default_rng(seed)
    informative = rng.normal(size=n)
    good = rng.random(n) < 1 / (1 + np.exp(3 * informative))
    base = rng.normal(size=(n, len(FEATURE_NAMES)))
    others = rng.normal(size=(n, len(CANDIDATE_NAMES) - 1))
    features = np.column_stack([base, others, informative])
    names = FEATURE_NAMES + CANDIDATE_NAMES[:-1] + ("flip_angle",)
    split = np.where(np.arange(n) < 2 * n // 3, "train", "test")
    return CalibrationData(features, np.where(good, 0.1, 1.0), split, names, group=np.full(n, "test"))


def test_an_informative_candidate_shows_as_an_auroc_gain():
    rows = {r["features"]: r["groups"]["all"] for r in ablation_rows(_synthetic_data())}
    assert list(rows) == ["base"] + [f"+ {c}" for c in CANDIDATE_NAMES] + ["+ all candidates"]
    assert rows["base"]["auroc"] < 0.6  # noise features: no better than chance, give or take
    assert rows["+ flip_angle"]["auroc"] > 0.8 and rows["+ all candidates"]["auroc"] > 0.8
    assert rows["+ rotation_sigma"]["auroc"] < 0.6


def test_the_tool_runs_the_model_and_writes_the_table(tmp_path, capsys):
    root = make_fake_cache(str(tmp_path / "cache"), {"val": 8, "test": 6}, size=160)
    out, report = tmp_path / "ablation.npz", tmp_path / "ablation.md"
    args = ["--model", str(resolve_model_path("")), "--data", root, "--split", "val", "test", "--out", str(out),
            "--calib-fraction", "0", "--threads", "1", "--batch-size", "4", "--report", str(report)]
    # the fake objects are unlike training renders: whether the model gets any of them within 30 deg depends on
    # the model; either way the features are written, and a fit is refused with a clear error when none is right
    assert main(args) in (0, 2)
    with np.load(out) as npz:
        arrays = {k: npz[k] for k in npz.files}
    assert tuple(arrays["feature_names"]) == FEATURE_NAMES + CANDIDATE_NAMES
    assert arrays["features"].shape == (14, len(FEATURE_NAMES) + len(CANDIDATE_NAMES))
    estimated = np.isfinite(arrays["errors"])
    assert estimated.sum() >= 6 and np.all(np.isfinite(arrays["features"][estimated][:, len(FEATURE_NAMES):]))
    arrays["errors"] = np.where(estimated, 1.0, arrays["errors"])  # every estimate off by 57 deg: no fit
    np.savez_compressed(out, **arrays)
    capsys.readouterr()
    assert main(args + ["--reuse"]) == 2 and "both below and above" in capsys.readouterr().err
    arrays["errors"] = np.where(np.arange(14) % 2 == 0, 0.1, arrays["errors"])  # half of them right: a fit exists
    np.savez_compressed(out, **arrays)
    assert main(args + ["--reuse"]) == 0
    assert report.read_text().count("\n| ") == 2 + len(CANDIDATE_NAMES) + 2  # header, rule, base, each, all
    assert len(json.loads(report.with_suffix(".json").read_text())) == len(CANDIDATE_NAMES) + 2
