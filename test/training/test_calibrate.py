"""Confidence calibration: logistic fit, isotonic (PAV), covariance table, unseen-category offsets, CLI."""

import json
import math

import numpy as np
import pytest

from starmap_ros.core.confidence import FEATURE_NAMES, ConfidenceModel
from training import calibrate as cal

F = len(FEATURE_NAMES)
TRUE_W = np.zeros(F)
TRUE_W[[0, 3, 6]] = [-2.0, 1.5, 0.8]
TRUE_B = 0.4


def true_probability(x):
    return 1.0 / (1.0 + np.exp(-(x @ TRUE_W + TRUE_B)))


def synthetic_npz(path, n=12000, seed=0, with_vectors=True):
    """Features ~ N(mu, sigma); P(error < 30 deg) follows a known logistic curve of three of them."""
    rng = np.random.default_rng(seed)
    mu, sigma = rng.normal(0, 3, F), rng.uniform(0.5, 4.0, F)
    z = rng.normal(size=(n, F))
    x = mu + sigma * z
    good = rng.uniform(size=n) < true_probability(z)
    angle = np.where(good, rng.uniform(0, math.radians(29.9), n), rng.uniform(math.radians(30.1), np.pi, n))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    split = rng.choice(["train", "calib", "test"], size=n, p=[0.5, 0.25, 0.25])
    arrays = dict(features=x, feature_names=np.array(FEATURE_NAMES), errors=angle, split=split,
                  group=np.where(rng.uniform(size=n) < 0.5, "procedural", "novel"))
    if with_vectors:
        arrays["error_vectors"] = axis * angle[:, None]
    np.savez(path, **arrays)
    return z, mu, sigma, good


def test_logistic_fit_recovers_known_weights():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(20000, 2))
    y = rng.uniform(size=20000) < 1 / (1 + np.exp(-(1.5 * x[:, 0] - 2.0 * x[:, 1] + 0.5)))
    w, b = cal.fit_logistic(x, y, l2=1e-6)
    np.testing.assert_allclose(w, [1.5, -2.0], atol=0.1)
    assert b == pytest.approx(0.5, abs=0.08)


def test_calibration_fit_recovers_a_known_probability_curve(tmp_path):
    z, mu, sigma, _ = synthetic_npz(tmp_path / "f.npz")
    data = cal.load_calibration_data(tmp_path / "f.npz")
    model = cal.fit_confidence_model(data)
    grid = np.random.default_rng(2).normal(size=(2000, F))
    fitted = model.predict(mu + sigma * grid)
    assert np.mean(np.abs(fitted - true_probability(grid))) < 0.04
    assert np.all(np.diff(model.isotonic_y) >= 0) and model.info["calibrated_on"] == "calib"
    report, _, _ = cal.evaluate_model(model, data)
    assert report["evaluated_on"] == "test" and report["all"]["ece"] < 0.05 and report["all"]["auroc"] > 0.8
    assert set(report) == {"evaluated_on", "error", "all", "group:novel", "group:procedural"}
    assert report["error"] == "plain"  # no error_kind in the file: the plain geodesic error


def test_isotonic_is_monotone_and_pools_violators():
    x, y = cal.fit_isotonic([1.0, 2.0, 3.0, 4.0], [1, 0, 1, 1])
    np.testing.assert_allclose(np.interp([1, 2, 3, 4], x, y), [0.5, 0.5, 1.0, 1.0])
    x, y = cal.fit_isotonic([0.2, 0.2, 0.7], [1, 0, 1])  # equal scores are one point
    np.testing.assert_allclose(x, [0.2, 0.7])
    np.testing.assert_allclose(y, [0.5, 1.0])
    rng = np.random.default_rng(3)
    s = rng.uniform(size=500)
    labels = rng.uniform(size=500) < s
    x, y = cal.fit_isotonic(s, labels)
    assert np.all(np.diff(x) > 0) and np.all(np.diff(y) >= 0)
    sse = np.sum((np.interp(s, x, y) - labels) ** 2)
    # the least-squares monotone fit beats every other monotone function of s, e.g. the true curve or a constant
    assert sse <= np.sum((s - labels) ** 2) and sse <= np.sum((labels.mean() - labels) ** 2)
    assert 2 < len(np.unique(y)) < 100


def test_covariance_table_is_psd_and_tracks_the_errors():
    rng = np.random.default_rng(5)
    for _ in range(20):
        p = rng.uniform(size=300)
        centres, matrices = cal.fit_covariance_table(p, None, rng.normal(size=(300, 3)) * rng.uniform(0, 1, 3), 6)
        assert np.all(np.diff(centres) > 0)
        for m in matrices:
            np.testing.assert_allclose(m, m.T, atol=1e-15)
            assert np.linalg.eigvalsh(m)[0] >= -1e-12
    p = rng.uniform(size=4000)
    angle = (1.0 - p) * 0.5  # confident objects have small errors
    centres, matrices = cal.fit_covariance_table(p, angle, None, 4)
    traces = np.trace(matrices, axis1=1, axis2=2)
    assert np.all(np.diff(traces) < 0)
    np.testing.assert_allclose(matrices[:, 0, 1], 0.0)  # isotropic without error vectors
    centres, _ = cal.fit_covariance_table(np.full(100, 0.5), np.ones(100), None, 5)
    assert centres.tolist() == [0.5]  # equal probabilities merge into one entry


def test_cli_writes_model_and_plot(tmp_path, capsys):
    synthetic_npz(tmp_path / "f.npz", n=3000)
    out, png = tmp_path / "model_confidence.json", tmp_path / "rel.png"
    assert cal.main(["--features", str(tmp_path / "f.npz"), "--out", str(out), "--plot", str(png)]) == 0
    model = ConfidenceModel.load(out)
    assert model.feature_names == FEATURE_NAMES and model.info["metrics"]["evaluated_on"] == "test"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(capsys.readouterr().out)["all"]["n"] == model.info["metrics"]["all"]["n"]
    for p in np.linspace(0, 1, 11):
        assert np.linalg.eigvalsh(model.rotation_covariance(p))[0] >= -1e-12


def test_cli_rejects_other_feature_names(tmp_path, capsys):
    np.savez(tmp_path / "bad.npz", features=np.zeros((4, 2)), feature_names=np.array(["a", "b"]),
             errors=np.zeros(4), split=np.array(["train"] * 4))
    assert cal.main(["--features", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "m.json")]) == 2
    assert "differ from this code's" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        cal.main(["--help"])
    assert exit_info.value.code == 0


def test_cli_measures_a_fitted_model_without_refitting(tmp_path, capsys):
    synthetic_npz(tmp_path / "fit.npz", n=3000)
    out = tmp_path / "model.json"
    assert cal.main(["--features", str(tmp_path / "fit.npz"), "--out", str(out)]) == 0
    fitted = json.loads(capsys.readouterr().out)
    before = out.read_bytes()
    # the same objects measured with the saved model give the fit's own figures, and the file is left alone
    assert cal.main(["--features", str(tmp_path / "fit.npz"), "--measure", str(out)]) == 0
    measured = json.loads(capsys.readouterr().out)
    assert measured["all"]["auroc"] == pytest.approx(fitted["all"]["auroc"])
    assert measured["all"]["ece"] == pytest.approx(fitted["all"]["ece"])
    assert out.read_bytes() == before
    with pytest.raises(SystemExit):
        cal.main(["--features", str(tmp_path / "fit.npz")])  # neither --out nor --measure


def test_category_offsets_recover_known_per_category_priors(tmp_path):
    """Labels from a known curve plus a per-category logit offset: the fit finds the offsets (centred), an
    unknown category gets the average prior, and a file without categories fits none."""
    rng = np.random.default_rng(5)
    n = 20000
    true_offsets = {"easy": 1.5, "mid": 0.0, "hard": -1.5}
    categories = rng.choice(list(true_offsets), size=n)
    z = rng.normal(size=(n, F))
    logit = z @ TRUE_W + TRUE_B + np.array([true_offsets[c] for c in categories])
    good = rng.uniform(size=n) < 1.0 / (1.0 + np.exp(-logit))
    angle = np.where(good, math.radians(10.0), math.radians(60.0))
    data = cal.CalibrationData(z, angle, np.full(n, "train"), FEATURE_NAMES, category=categories)
    model = cal.fit_confidence_model(data, l2=1e-6, isotonic=False)
    centre = np.mean([true_offsets[c] for c in categories])
    for name, value in true_offsets.items():
        assert model.category_offsets[name] == pytest.approx(value - centre, abs=0.12)
    assert model.info["category_prior"] is True
    x = np.zeros(F)
    assert model.predict(x, "easy") > model.predict(x, "hard")
    assert model.predict(x, "never_seen") == pytest.approx(model.predict(x))  # average prior
    assert ConfidenceModel.from_json(json.loads(json.dumps(model.to_json()))) == model  # offsets round-trip
    plain = cal.fit_confidence_model(cal.CalibrationData(z, angle, np.full(n, "train"), FEATURE_NAMES))
    assert plain.category_offsets == {} and plain.info["category_prior"] is False
    with pytest.raises(ValueError, match="categories for"):
        model.predict(np.zeros((2, F)), ["easy"])


def test_unseen_category_offset_is_fitted_on_novel_objects_and_scored_leaving_each_category_out():
    """Seen categories follow the known curve; the novel group's categories are 1.5 logits harder. Their fit
    objects stay out of the main fit (its weights match the seen curve) and set the unseen offset; a named
    category the model lacks gets it, None and "" keep the average prior; the report scores the novel test
    objects with offsets fitted without the scored category."""
    rng = np.random.default_rng(6)
    n = 24000
    novel = rng.uniform(size=n) < 0.3
    categories = np.where(novel, rng.choice(["bed", "boat", "shelf"], size=n), rng.choice(["car", "chair"], size=n))
    z = rng.normal(size=(n, F))
    good = rng.uniform(size=n) < 1.0 / (1.0 + np.exp(-(z @ TRUE_W + TRUE_B - 1.5 * novel)))
    angle = np.where(good, math.radians(10.0), math.radians(60.0))
    split = np.where(rng.uniform(size=n) < 0.7, "train", "test")
    data = cal.CalibrationData(z, angle, split, FEATURE_NAMES, group=np.where(novel, "novel", "val"),
                               category=categories)
    model = cal.fit_confidence_model(data, l2=1e-6)
    np.testing.assert_allclose(model.weights[[0, 3, 6]], TRUE_W[[0, 3, 6]], atol=0.12)
    assert model.unseen_category_offset == pytest.approx(-1.5, abs=0.25)
    assert model.info["n_unseen_fit"] == int(np.sum(novel & (split == "train")))
    assert set(model.category_offsets) == {"car", "chair"}
    x = np.zeros(F)
    assert model.predict(x, "bed") < model.predict(x, "unknown_id") + 1e-12 < model.predict(x) + 1e-12
    assert model.predict(x, "") == model.predict(x, None) == model.predict(x)
    assert ConfidenceModel.from_json(json.loads(json.dumps(model.to_json()))) == model
    report, _, _ = cal.evaluate_model(model, data)
    loco = report["group:novel"]["leave_one_category_out"]
    assert set(loco["offsets"]) == {"bed", "boat", "shelf"}
    assert all(v == pytest.approx(-1.5, abs=0.35) for v in loco["offsets"].values())
    assert loco["ece"] < 0.05 and "leave_one_category_out" not in report["group:val"]
    without_prior = cal.fit_confidence_model(data, l2=1e-6, category_prior=False)
    assert without_prior.unseen_category_offset == 0.0 and without_prior.info["n_unseen_fit"] == 0


def test_a_model_json_without_the_unseen_offset_reads_as_the_average_prior():
    model = ConfidenceModel(FEATURE_NAMES, np.zeros(F), np.ones(F), TRUE_W, TRUE_B, [0.5], [np.eye(3)],
                            category_offsets={"car": 1.0}, unseen_category_offset=-2.0)
    obj = model.to_json()
    del obj["logistic"]["unseen_category_offset"]
    old = ConfidenceModel.from_json(obj)
    assert old.unseen_category_offset == 0.0
    x = np.zeros(F)
    assert old.predict(x, "boat") == pytest.approx(old.predict(x))
    assert model.predict(x, "boat") < model.predict(x) < model.predict(x, "car")
    with pytest.raises(ValueError, match="finite"):
        ConfidenceModel(FEATURE_NAMES, np.zeros(F), np.ones(F), TRUE_W, TRUE_B, [0.5], [np.eye(3)],
                        unseen_category_offset=float("nan"))


def test_missing_template_features_are_kept_and_standardised_without_them(tmp_path):
    z, mu, sigma, good = synthetic_npz(tmp_path / "f.npz", n=4000)
    with np.load(tmp_path / "f.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    column = FEATURE_NAMES.index("template_angle")
    missing = np.arange(len(arrays["errors"])) % 4 == 0  # a quarter of the objects: no template
    arrays["features"][missing, column] = np.nan
    arrays["features"][1, FEATURE_NAMES.index("residual")] = np.nan  # not imputable: that row is dropped
    np.savez(tmp_path / "g.npz", **arrays)
    data = cal.load_calibration_data(tmp_path / "g.npz")
    assert data.dropped == 1 and np.isnan(data.features[:, column]).sum() == missing.sum()
    mean, std = cal.standardisation(data.features)
    present = data.features[~np.isnan(data.features[:, column]), column]
    assert mean[column] == pytest.approx(present.mean()) and std[column] == pytest.approx(present.std())
    model = cal.fit_confidence_model(data)
    p = model.predict(data.features)
    assert np.all(np.isfinite(p))  # every kept object gets a confidence, with or without its template


def test_cross_fitted_calibration_is_less_over_confident_than_in_sample():
    """Few objects and many features: the in-sample logistic probabilities are more extreme than a new object's,
    so an isotonic table fitted on them is over-confident on held-out objects; out-of-fold probabilities are as
    extreme as a new object's and calibrate it (the same weights either way)."""
    rng = np.random.default_rng(0)
    n_fit, n_test = 80, 20000
    z = rng.normal(size=(n_fit + n_test, F))
    logit = 1.2 * z[:, 0]  # one informative feature, the other F - 1 are noise the small fit overfits
    good = rng.uniform(size=len(z)) < 1.0 / (1.0 + np.exp(-logit))
    angle = np.where(good, math.radians(10.0), math.radians(60.0))
    split = np.where(np.arange(len(z)) < n_fit, "train", "test")
    data = cal.CalibrationData(z, angle, split, FEATURE_NAMES)
    in_sample = cal.fit_confidence_model(data, l2=1e-4, cross_fit=0)
    crossed = cal.fit_confidence_model(data, l2=1e-4, cross_fit=5)
    np.testing.assert_array_equal(in_sample.weights, crossed.weights)
    assert in_sample.info["calibrated_on"] == "train" and crossed.info["calibrated_on"] == "train, cross-fitted"
    assert in_sample.info["cross_fit_auroc"] is None and 0.5 < crossed.info["cross_fit_auroc"] < 1.0
    ece = {name: cal.evaluate_model(m, data)[0]["all"]["ece"] for name, m in (("in", in_sample), ("x", crossed))}
    assert ece["x"] < 0.5 * ece["in"], ece
    held = split == "test"
    brier = {name: np.mean((m.predict(z[held]) - good[held]) ** 2) for name, m in (("in", in_sample), ("x", crossed))}
    assert brier["x"] < brier["in"], brier
    p = cal.out_of_fold_probabilities(z[:n_fit], good[:n_fit], None, 1e-4, folds=5)
    assert p.shape == (n_fit,) and np.all((p > 0) & (p < 1))
    with pytest.raises(ValueError, match="one label only"):
        cal.out_of_fold_probabilities(z[:10], np.arange(10) == 0, None, 1e-4, folds=2)


def test_cli_refuses_a_negative_fold_count(tmp_path, capsys):
    synthetic_npz(tmp_path / "f.npz", n=200)
    with pytest.raises(SystemExit):
        cal.main(["--features", str(tmp_path / "f.npz"), "--out", str(tmp_path / "m.json"), "--cross-fit", "-1"])
    assert "--cross-fit must be >= 0" in capsys.readouterr().err


def test_the_unseen_offset_acts_after_the_table_and_old_files_keep_it_before():
    """An isotonic table that is 0 below p = 0.3 (fitted on seen categories): with the offset before the table an
    unseen object at the seen objects' p = 0.5 is pushed into that flat 0; after the table it keeps a probability
    on the table's logit scale. Seen categories and files without the field are unchanged."""
    common = dict(isotonic_x=[0.0, 0.3, 1.0], isotonic_y=[0.0, 0.0, 1.0], category_offsets={"car": 0.0},
                  unseen_category_offset=-2.0)
    before = ConfidenceModel(FEATURE_NAMES, np.zeros(F), np.ones(F), np.zeros(F), 0.0, [0.5], [np.eye(3)], **common)
    after = ConfidenceModel(**{**before.__dict__, "unseen_offset_after_table": True})
    x = np.zeros(F)  # logit 0: p = 0.5, table(0.5) = 2 / 7
    table = (0.5 - 0.3) / 0.7
    assert before.predict(x, "boat") == 0.0  # sigmoid(-2) = 0.12 < 0.3
    assert after.predict(x, "boat") == pytest.approx(1.0 / (1.0 + math.exp(-(math.log(table / (1 - table)) - 2.0))))
    assert after.predict(x, "car") == before.predict(x, "car") == pytest.approx(table)
    assert after.predict(x) == before.predict(x) == pytest.approx(table)
    batch = after.predict(np.zeros((3, F)), ["boat", "car", ""])
    np.testing.assert_allclose(batch, [after.predict(x, "boat"), table, table])
    assert cal.unseen_probability(after, np.zeros(1), -2.0)[0] == pytest.approx(after.predict(x, "boat"))
    assert cal.unseen_probability(before, np.zeros(1), -2.0)[0] == 0.0
    obj = after.to_json()
    assert ConfidenceModel.from_json(json.loads(json.dumps(obj))) == after
    del obj["logistic"]["unseen_offset_after_table"]
    assert ConfidenceModel.from_json(obj) == before
