"""Calibration data for the orientation confidence from held-out renders, through the evaluation's pipeline.

    python -m training.confidence_data --model starmap_ros/models/starmap_default.onnx --data data/confidence \\
        --split val test novel --out data/confidence/features.npz

Each object of the named splits goes through the evaluation's per-object path (``training.eval_objects``:
``prepare_record`` crops it as the node does, one batched model call, ``decode_variants`` decodes it with
``StarMapPipeline.process_outputs``), and its "predicted/depth" result, the one the node publishes, gives:
``features`` (``core.confidence.object_confidence_features``; NaN without an estimate), ``errors`` (the
evaluation's rotation error in the real camera's optical frame, radians; NaN without an estimate) and
``error_vectors`` ``so3_log(R_true @ R_pred^T)`` of those rotations (rad, optical x, y, z axes). With
``--error symmetry`` (the default) R_true is the equivalent of the true rotation nearest to the prediction under
the view's declared symmetry (``core.symmetry.nearest_equivalent``), so ``errors`` is the symmetry-aware error
of the evaluation tables: a bottle turned by its own symmetry is not wrong, and its confidence must not say so.
``--error plain`` uses the true rotation itself. Both errors are kept (``sym_errors``, ``plain_errors``), and
``error_kind`` names the one in ``errors``.

The .npz is ``training.calibrate``'s format. ``split`` holds the role: objects of ``--fit-splits`` and every
object of a ``--fit-data`` folder are ``train`` (logistic fit; novel ones the unseen-category offset) or, a
seeded ``--calib-fraction`` of them, ``calib`` (isotonic and covariance; with fraction 0 calibrate uses
``train`` for both); every other split is ``test``. ``group`` is the data split the object came from (the
per-split figures); also ``category``, ``status`` (the pipeline's) and ``source``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from starmap_ros.core.confidence import FEATURE_NAMES, object_confidence_features
from starmap_ros.core.geometry import rotation_error, so3_log, view_to_optical
from starmap_ros.core.symmetry import Symmetry, nearest_equivalent
from starmap_ros.runtime.results import ObjectResult
from training.eval_objects import EvalConfig, decode_variants, evaluation_pipeline, prepare_record
from training.records import SampleRecord, read_records

PREDICTED_KEY = "predicted/depth"  # what the node publishes: predicted channels, depth (similarity) solver


ERROR_KINDS = ("symmetry", "plain")


def view_symmetry(record: SampleRecord) -> Symmetry:
    """The view's effective symmetry from the record; none where the record declares none (real datasets, or
    synthetic data generated before the symmetry records), as the evaluation reads it (``eval_objects``)."""
    return Symmetry.from_text(record.extra.get("view_symmetry", "none"))


def object_row(result: ObjectResult | None, record: SampleRecord, error_kind: str = "symmetry") -> tuple:
    """(features (F,), error rad, error vector (3,) rad, status, plain error rad, symmetry-aware error rad) of one
    object; ``error_kind`` picks which error (and vector) is the calibration target. NaN without an estimate."""
    nan_features = np.full(len(FEATURE_NAMES), np.nan)
    symmetry = view_symmetry(record) if error_kind == "symmetry" else Symmetry()
    if result is None or result.rotation_optical is None:
        status = "rejected_box" if result is None else result.status
        return nan_features, float("nan"), np.full(3, np.nan), status, float("nan"), float("nan")
    features = object_confidence_features(result)
    predicted = np.asarray(result.rotation_optical)
    true_optical = view_to_optical(record.camera_rotation())  # the real camera, as the evaluation scores it
    nearest = nearest_equivalent(predicted, true_optical, symmetry)
    plain, aware = float(rotation_error(predicted, true_optical)), float(rotation_error(predicted, nearest))
    target = nearest if error_kind == "symmetry" else true_optical
    vector = np.asarray(so3_log(target @ predicted.T), dtype=np.float64)
    error = aware if error_kind == "symmetry" else plain
    return (nan_features if features is None else features), error, vector, result.status, plain, aware


def records_rows(runner, records: list[SampleRecord], root: str, templates, config: EvalConfig,
                 error_kind: str = "symmetry", extras=None, extra_names: tuple[str, ...] = ()) -> list[tuple]:
    """``object_row`` of every record, ``config.batch_size`` crops per model call (the evaluation's loop).

    extras: None, or ``extras(pipeline, batch, cropped, decoded, config) -> list of (E,)`` called once per model
    call with the crops (M, 3, S, S), the M prepared records that have a crop, their decoded results and the
    config; each row's features get its record's E = len(extra_names) values appended (NaN for a record without
    a crop). For candidate features (``training.confidence_ablation``); the shipped confidence uses none."""
    pipeline = evaluation_pipeline(runner, templates, config)
    rows = []
    for begin in range(0, len(records), config.batch_size):
        prepared = [prepare_record(pipeline, r, root, config) for r in records[begin : begin + config.batch_size]]
        cropped = [p for p in prepared if p.has_crop]
        results: dict[int, ObjectResult] = {}
        appended: dict[int, np.ndarray] = {}
        if cropped:
            batch = np.concatenate([p.crops.batch for p in cropped])
            decoded = decode_variants(pipeline, np.asarray(pipeline.runner.run(batch)), cropped, config)[PREDICTED_KEY]
            results = {id(p): r for p, r in zip(cropped, decoded)}
            if extras is not None:
                appended = {id(p): np.asarray(v, np.float64) for p, v in
                            zip(cropped, extras(pipeline, batch, cropped, decoded, config))}
        for p in prepared:
            row = object_row(results.get(id(p)), p.record, error_kind)
            if extras is not None:
                row = (np.concatenate([row[0], appended.get(id(p), np.full(len(extra_names), np.nan))]), *row[1:])
            rows.append(row)
    return rows


def assign_roles(groups: np.ndarray, fit_splits, calib_fraction: float, seed: int, sources=None,
                 fit_sources=()) -> np.ndarray:
    """Role per object: ``train`` / ``calib`` for the fit splits and for every object whose source (data folder,
    (N,) strings) is one of ``fit_sources`` (a seeded random ``calib_fraction`` is calib), ``test`` for the rest."""
    rng = np.random.default_rng(seed)
    fit = np.isin(groups, list(fit_splits))
    if sources is not None and fit_sources:
        fit |= np.isin(np.asarray(sources).astype(str), [str(s) for s in fit_sources])
    roles = np.where(fit, "train", "test").astype("<U5")
    roles[fit & (rng.random(len(groups)) < calib_fraction)] = "calib"
    return roles


def collect(runner, data_dirs, splits, templates_for, config: EvalConfig, max_objects: int | None = None,
            error_kind: str = "symmetry", extras=None, extra_names: tuple[str, ...] = ()) -> dict:
    """The .npz arrays (without roles) of every ``split`` of every data folder (missing split files skipped);
    ``extras`` (``records_rows``) appends the features ``extra_names`` after ``FEATURE_NAMES``."""
    rows, groups, categories, sources, undeclared = [], [], [], [], 0
    for data in data_dirs:
        for split in splits:
            path = os.path.join(data, f"{split}.jsonl")
            if not os.path.isfile(path):
                print(f"confidence_data: no {path}; split {split!r} skipped", file=sys.stderr)
                continue
            records = read_records(path)[:max_objects]
            undeclared += sum("view_symmetry" not in r.extra for r in records)
            rows += records_rows(runner, records, data, templates_for(data), config, error_kind, extras,
                                 extra_names)
            groups += [split] * len(records)
            categories += [r.category for r in records]
            sources += [str(data)] * len(records)
    if not rows:
        raise ValueError(f"none of the splits {list(splits)} exist in {list(map(str, data_dirs))}")
    if error_kind == "symmetry" and undeclared:
        print(f"confidence_data: {undeclared} of {len(rows)} records declare no view_symmetry and are scored as not "
              "symmetric (regenerate synthetic data made before the symmetry records)", file=sys.stderr)
    return {"features": np.stack([r[0] for r in rows]), "errors": np.array([r[1] for r in rows]),
            "error_vectors": np.stack([r[2] for r in rows]), "status": np.array([r[3] for r in rows]),
            "plain_errors": np.array([r[4] for r in rows]), "sym_errors": np.array([r[5] for r in rows]),
            "error_kind": np.array(error_kind),
            "group": np.array(groups), "category": np.array(categories), "source": np.array(sources),
            "feature_names": np.array(FEATURE_NAMES + tuple(extra_names))}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.confidence_data", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", required=True, help="ONNX model (run with ONNX Runtime, as the node does)")
    p.add_argument("--data", required=True, nargs="+", help="data cache folder(s) with <split>.jsonl and images")
    p.add_argument("--split", nargs="+", default=["val", "test", "novel"],
                   help="splits to read (default: val test novel; a missing split file is skipped)")
    p.add_argument("--fit-splits", nargs="*", default=["val"],
                   help="splits whose objects fit the model (roles train / calib); the rest are test (default: val)")
    p.add_argument("--fit-data", nargs="*", default=[],
                   help="data folders (also named in --data) whose objects of every split fit the model; their "
                        "novel objects (categories the network never trained on) fit the unseen-category offset "
                        "(training.calibrate)")
    p.add_argument("--calib-fraction", type=float, default=0.5,
                   help="fraction of the fit objects used for the isotonic step and the covariance (default 0.5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the train / calib assignment")
    p.add_argument("--out", required=True, type=Path, help=".npz to write (training.calibrate's format)")
    p.add_argument("--threads", type=int, default=2, help="ONNX Runtime threads")
    p.add_argument("--batch-size", type=int, default=32, help="crops per inference call")
    p.add_argument("--threshold", type=float, default=0.05, help="starmap peak threshold (the node's default)")
    p.add_argument("--error", choices=ERROR_KINDS, default="symmetry",
                   help="calibration target: the symmetry-aware error (default; needs records with view_symmetry) "
                        "or the plain geodesic error")
    p.add_argument("--max-objects", type=int, default=None, help="read only the first N objects per split")
    return p


def arrays_from_args(args: argparse.Namespace, extras=None, extra_names: tuple[str, ...] = ()) -> dict:
    """The .npz arrays, roles included, of ``build_parser``'s arguments; ``extras`` / ``extra_names`` as for
    ``collect``. Raises ValueError naming a bad argument or missing data."""
    from starmap_ros.runtime.session import StarMapSession
    from training.evaluate import PredictorRunner, resolve_templates
    from training.train import target_sigma

    if not 0.0 <= args.calib_fraction < 1.0:
        raise ValueError("--calib-fraction must be in [0, 1) (the train role needs objects)")
    unknown = [d for d in args.fit_data if d not in args.data]
    if unknown:
        raise ValueError(f"--fit-data {unknown} must also be given in --data")
    session = StarMapSession(args.model, threads=args.threads)
    runner = PredictorRunner(session.spec, session.run)
    trained_sigma = session.spec.config().get("train_config", {}).get("sigma")
    config = EvalConfig(threshold=args.threshold, batch_size=args.batch_size,
                        sigma=target_sigma(trained_sigma, session.spec.output_size))

    def templates_for(data: str):
        return resolve_templates(argparse.Namespace(templates=None, data=data), session.spec)[0]

    arrays = collect(runner, args.data, args.split, templates_for, config, args.max_objects, args.error, extras,
                     extra_names)
    arrays["split"] = assign_roles(arrays["group"], args.fit_splits, args.calib_fraction, args.seed,
                                   arrays["source"], args.fit_data)
    return arrays


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        arrays = arrays_from_args(args)
    except ValueError as error:
        print(f"confidence_data: {error}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    estimated = np.isfinite(arrays["errors"])
    summary = {role: int(np.sum(arrays["split"] == role)) for role in ("train", "calib", "test")}
    print(f"confidence_data: {len(estimated)} objects ({int(estimated.sum())} with an estimate), roles {summary}, "
          f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
