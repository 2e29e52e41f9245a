"""Ablation of candidate orientation-confidence features: does more of what the pipeline knows raise the AUROC?

    python -m training.confidence_ablation --model starmap_ros/models/starmap_default.onnx \\
        --data data/confidence_fit data/confidence_fit_novel data/confidence --split val test novel \\
        --fit-splits val --fit-data data/confidence_fit_novel --calib-fraction 0 --seed 0 \\
        --out data/confidence/ablation.npz --report reports/confidence_ablation.md

(``make confidence-ablation``.) The objects, roles and fit are ``make confidence``'s (``training.confidence_data``,
then ``training.calibrate``'s ``fit_confidence_model`` with its defaults); the shipped features
(``core.confidence_features.FEATURE_NAMES``) are the base, and each candidate below is added alone, then all
together. Each row gives the AUROC and the ECE of every held-out group, so a candidate that is worth its cost
shows as a gain beyond the sampling noise (the report's ECE noise floor; the AUROC's standard error is about
0.017 on the 600 test objects, Hanley and McNeil 1982).

Candidates (``CANDIDATE_NAMES``), per object, from the depth (similarity) fit of the predicted canonical points
to the view-frame points that the node publishes:
- ``jackknife_max_angle``, ``jackknife_mean_angle`` (radians): how far the fitted rotation moves when one keypoint
  is left out (largest and mean over the keypoints; pi where the rest is degenerate): a fit that hangs on one
  keypoint is fragile.
- ``rotation_sigma`` (radians): the first-order standard deviation of the fitted rotation, sigma / (scale *
  sqrt(n_eff * lambda_k)) summed in quadrature over the three axes, where sigma is the noise per coordinate
  estimated from the weighted residual (crop-side units, 3N coordinates against 7 fitted parameters), n_eff =
  1 / sum(w^2) of the normalised weights and lambda_k the eigenvalues of the weighted inertia tensor of the
  centred canonical points (canonical units^2).
- ``refine_angle`` (radians): how far the depth solver's refinement (``core.depth_refine``, the shipped
  ``depth_weight`` and ``refine_max_deg``) moved the rotation from the closed-form fit: where the down-weighted
  depth and the image positions disagree with the depth channel, the pose is less certain.
- ``flip_angle`` (radians): the angle between the orientation decoded from the crop and the one decoded from the
  mirrored crop mapped back (``runtime.flip_test.mirror_output``): the network's second opinion, for twice the
  model time (pi where the mirrored crop gives no estimate).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from starmap_ros.core.confidence import FEATURE_NAMES
from starmap_ros.core.confidence_features import object_fit_points
from starmap_ros.core.depth_refine import refine_similarity
from starmap_ros.core.geometry import rotation_error, similarity_transform
from starmap_ros.runtime.flip_test import mirror_output
from training.calibrate import CalibrationData, evaluate_model, fit_confidence_model, load_calibration_data
from training.confidence_data import PREDICTED_KEY, arrays_from_args, build_parser
from training.eval_objects import decode_variants

CANDIDATE_NAMES = ("jackknife_max_angle", "jackknife_mean_angle", "rotation_sigma", "refine_angle", "flip_angle")


def jackknife_angles(canview, points_view, weights) -> tuple[float, float]:
    """(largest, mean) angle in radians between the similarity fit of all N points (canview (N, 3) ->
    points_view (N, 3), weights (N,)) and each fit leaving one point out; pi for a degenerate leave-one-out fit."""
    _, full, _ = similarity_transform(canview, points_view, weights)
    angles = []
    for i in range(len(weights)):
        keep = np.arange(len(weights)) != i
        try:
            _, rotation, _ = similarity_transform(canview[keep], points_view[keep], weights[keep])
            angles.append(float(rotation_error(full, rotation)))
        except ValueError:
            angles.append(math.pi)
    return max(angles), float(np.mean(angles))


def rotation_sigma(canview, points_view, weights) -> float:
    """First-order standard deviation (radians) of the similarity fit's rotation (module docstring): for
    isotropic noise sigma per coordinate, Cov(rotation vector) = sigma^2 / (scale^2 n_eff) * inertia^-1, and this
    is sqrt(trace Cov); inf when the canonical points are (nearly) collinear. canview (N, 3), points_view (N, 3),
    weights (N,) as for ``jackknife_angles``."""
    w = np.asarray(weights, dtype=np.float64) / float(np.sum(weights))
    n = len(w)
    scale, rotation, translation = similarity_transform(canview, points_view, w)
    residual = points_view - (scale * canview @ rotation.T + translation)
    # 3N coordinates against 7 fitted parameters (scale, rotation, translation)
    noise_var = float(w @ np.sum(residual**2, axis=1)) * n / max(3 * n - 7, 1)
    centred = canview - w @ canview
    inertia = np.eye(3) * float(w @ np.sum(centred**2, axis=1)) - (centred * w[:, None]).T @ centred
    eigenvalues = np.linalg.eigvalsh(0.5 * (inertia + inertia.T))
    if eigenvalues[0] <= 1e-12:
        return math.inf
    n_eff = 1.0 / float(np.sum(w**2))
    return math.sqrt(noise_var * float(np.sum(1.0 / eigenvalues)) / n_eff) / max(scale, 1e-12)


def refine_angle(canview, points_view, weights) -> float:
    """Radians between the closed-form similarity fit and the shipped refinement of it (``core.depth_refine``'s
    defaults); arrays as for ``jackknife_angles``."""
    scale, rotation, _ = similarity_transform(canview, points_view, weights)
    refined, _, _, _ = refine_similarity(canview, points_view, np.asarray(weights, dtype=np.float64),
                                         np.array([len(weights)]), rotation[None], np.array([scale]))
    return float(rotation_error(rotation, refined[0]))


def geometric_candidates(result) -> np.ndarray:
    """(4,): jackknife_max_angle, jackknife_mean_angle, rotation_sigma, refine_angle of one ``ObjectResult``
    (NaN without an estimate)."""
    fit = None if result is None else object_fit_points(result)
    if fit is None:
        return np.full(4, np.nan)
    points = tuple(np.asarray(a, dtype=np.float64) for a in fit[:3])
    try:
        return np.array([*jackknife_angles(*points), rotation_sigma(*points), refine_angle(*points)])
    except ValueError:
        return np.full(4, np.nan)  # degenerate points: the base features are NaN too


def flip_angle(result, mirrored) -> float:
    """Radians between the optical-frame orientations of the crop's and the mirrored crop's results; NaN without
    an estimate of the crop, pi without one of the mirrored crop."""
    if result is None or result.rotation_optical is None:
        return math.nan
    if mirrored is None or mirrored.rotation_optical is None:
        return math.pi
    return float(rotation_error(result.rotation_optical, mirrored.rotation_optical))


def candidate_extras(pipeline, batch, cropped, decoded, config) -> list[np.ndarray]:
    """``training.confidence_data.records_rows``'s extras hook: the ``CANDIDATE_NAMES`` values (5,) of each
    cropped record, the mirrored crops run as one more model call."""
    mirrored_out = mirror_output(np.asarray(pipeline.runner.run(np.ascontiguousarray(batch[..., ::-1]))))
    mirrored = decode_variants(pipeline, mirrored_out, cropped, config)[PREDICTED_KEY]
    return [np.append(geometric_candidates(r), flip_angle(r, m)) for r, m in zip(decoded, mirrored)]


def with_columns(data: CalibrationData, names) -> CalibrationData:
    """The objects of ``data`` with only the feature columns ``names`` (in that order)."""
    index = [data.feature_names.index(n) for n in names]
    return CalibrationData(**{**data.__dict__, "features": data.features[:, index], "feature_names": tuple(names)})


def ablation_rows(data: CalibrationData, candidates=CANDIDATE_NAMES) -> list[dict]:
    """One row per feature set (the base ``FEATURE_NAMES``, base + each candidate, base + all): its name and,
    per held-out group of ``evaluate_model``'s report, n, AUROC, ECE and the ECE noise floor."""
    sets = [("base", FEATURE_NAMES)] + [(f"+ {c}", FEATURE_NAMES + (c,)) for c in candidates]
    if len(candidates) > 1:
        sets.append(("+ all candidates", FEATURE_NAMES + tuple(candidates)))
    rows = []
    for label, names in sets:
        subset = with_columns(data, names)
        report, _, _ = evaluate_model(fit_confidence_model(subset), subset)
        groups = {k: {m: report[k][m] for m in ("n", "auroc", "ece", "ece_noise_floor")}
                  for k in report if isinstance(report[k], dict)}
        rows.append({"features": label, "groups": groups})
    return rows


def markdown_table(rows: list[dict]) -> str:
    """The rows as a markdown table: AUROC / ECE per group."""
    groups = list(rows[0]["groups"])
    head = "| features | " + " | ".join(f"{g.removeprefix('group:')} (n={rows[0]['groups'][g]['n']}) AUROC / ECE"
                                         for g in groups) + " |"
    lines = [head, "| --- |" + " --- |" * len(groups)]
    for row in rows:
        cells = [f"{row['groups'][g]['auroc']:.3f} / {row['groups'][g]['ece']:.3f}" for g in groups]
        lines.append(f"| {row['features']} | " + " | ".join(cells) + " |")
    floors = ", ".join(f"{g.removeprefix('group:')} {rows[0]['groups'][g]['ece_noise_floor']:.3f}" for g in groups)
    return "\n".join(lines) + f"\n\nECE noise floor of the base fit (a calibrated model's mean ECE): {floors}.\n"


def main(argv=None) -> int:
    parser = build_parser()
    parser.prog = "python -m training.confidence_ablation"
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument("--report", type=Path, default=None,
                        help="markdown table to write (also printed; a .json of the rows beside it)")
    parser.add_argument("--reuse", action="store_true",
                        help="read --out if it exists instead of running the model again")
    args = parser.parse_args(argv)
    try:
        if not (args.reuse and args.out.is_file()):
            arrays = arrays_from_args(args, candidate_extras, CANDIDATE_NAMES)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(args.out, **arrays)
        rows = ablation_rows(load_calibration_data(args.out, expected_features=None))
    except (OSError, ValueError) as error:
        print(f"confidence_ablation: {error}", file=sys.stderr)
        return 2
    table = markdown_table(rows)
    print(table)
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(f"# Candidate confidence features ({args.model})\n\n{table}")
        args.report.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
