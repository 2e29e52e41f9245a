"""`starmap-bag run` with the node's refiner (issue 17): confidence, covariance and track ids in results.jsonl and
~/detections, the confidence file and low_confidence count in summary.json, and temporal_filter so3 changing
only the filtered fields."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.run import RunOptions, run_bag
from starmap_ros.bag.storage import BagError
from starmap_ros.core.geometry import matrix_from_quaternion, rotation_error
from starmap_ros.runtime.package_files import find_package_file
from test.bag.bag_factory import PERIOD_NS, START_NS, Scene, make_scenes, tiny_model, write_bag

SHIPPED_CONFIDENCE = "models/starmap_default.confidence.json"
FILTERED_FIELDS = {"quaternion", "rotation_optical", "raw_quaternion"}
FRAMES = 6


def still_scenes(frames: int = FRAMES, seed: int = 0) -> list[Scene]:
    """One scene seen ``frames`` times with fresh pixel noise (+-10 grey levels): the same boxes and truth, an
    orientation that wobbles by a few degrees from frame to frame."""
    base = make_scenes(1, seed=7)[0]
    rng = np.random.default_rng(seed)
    out = []
    for i in range(frames):
        noisy = np.clip(base.image.astype(int) + rng.integers(-10, 11, base.image.shape), 0, 255).astype(np.uint8)
        out.append(Scene(START_NS + i * PERIOD_NS, noisy, base.boxes.copy(), list(base.class_ids),
                         list(base.quaternions), list(base.keypoints)))
    return out


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """(root, the tiny model with the shipped confidence JSON beside it, that JSON, a still-scene bag)."""
    root = tmp_path_factory.mktemp("run_refine")
    model = tiny_model(root)
    confidence = root / "tiny.confidence.json"
    shutil.copy(find_package_file(SHIPPED_CONFIDENCE), confidence)
    bag = write_bag(root / "still", still_scenes())
    return root, model, confidence, bag


def _params(path: Path, **values) -> Path:
    path.write_text(yaml.safe_dump({"starmap_node": {"ros__parameters": values}}))
    return path


def _run(bag, out, model, params=None):
    summary = run_bag(bag, out, params, RunOptions(model=str(model), progress=False))
    records = [json.loads(line) for line in (Path(out) / "results.jsonl").read_text().splitlines()]
    return summary, records


def _angle(q1, q2) -> float:
    return float(rotation_error(matrix_from_quaternion(q1), matrix_from_quaternion(q2)))


def test_records_and_detections_carry_confidence_covariance_and_tracks(setup, tmp_path):
    root, model, confidence, bag = setup
    summary, records = _run(bag, tmp_path / "out", model)
    assert summary["refine"]["confidence_model"] == str(confidence)
    assert summary["refine"]["temporal_filter"] == "none" and summary["refine"]["low_confidence"] == 0
    assert len(records) == 2 * FRAMES
    for record in records:
        assert record["status"] == "ok" and 0.0 <= record["confidence"] <= 1.0
        cov = np.array(record["rotation_covariance"])
        assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh((cov + cov.T) / 2) >= -1e-12)
        assert record["raw_quaternion"] is None  # nothing filtered, nothing hidden
    # one track per detection, the same over the still scene
    tracks = {r["detection_index"]: set() for r in records}
    for r in records:
        tracks[r["detection_index"]].add(r["track_id"])
    assert all(len(ids) == 1 for ids in tracks.values()) and len({min(i) for i in tracks.values()}) == 2
    # ~/detections in the output bag: score = confidence, rotation block = the covariance
    with BagReader(tmp_path / "out" / "bag") as reader:
        arrays = [m.msg for m in reader.messages(["/starmap_node/detections"])]
    assert len(arrays) == FRAMES
    for frame, array in enumerate(arrays):
        for index, detection in enumerate(array.detections):
            record = next(r for r in records if r["frame"] == frame and r["detection_index"] == index)
            hypothesis = detection.results[0]
            assert hypothesis.hypothesis.score == pytest.approx(record["confidence"], abs=1e-12)
            block = np.asarray(hypothesis.pose.covariance).reshape(6, 6)[3:, 3:]
            np.testing.assert_allclose(block, record["rotation_covariance"], atol=1e-12)


def test_so3_run_differs_from_none_only_in_the_filtered_fields(setup, tmp_path):
    root, model, _, bag = setup
    _, plain = _run(bag, tmp_path / "none", model, _params(tmp_path / "none.yaml", temporal_filter="none"))
    _, smooth = _run(bag, tmp_path / "so3", model, _params(tmp_path / "so3.yaml", temporal_filter="so3"))
    assert len(plain) == len(smooth) == 2 * FRAMES
    for a, b in zip(plain, smooth):
        assert {k: v for k, v in a.items() if k not in FILTERED_FIELDS} == \
            {k: v for k, v in b.items() if k not in FILTERED_FIELDS}
        assert b["raw_quaternion"] is not None
        assert _angle(b["raw_quaternion"], a["quaternion"]) < 1e-9  # the raw estimate kept is the unfiltered one
    first = [b for b in smooth if b["frame"] == 0]
    assert all(_angle(b["quaternion"], b["raw_quaternion"]) < 1e-9 for b in first)  # a track starts as measured
    later = [b for b in smooth if b["frame"] > 0]
    assert max(_angle(b["quaternion"], b["raw_quaternion"]) for b in later) > np.radians(0.5)

    def jitter(records, key):  # median frame-to-frame angle per detection over the still scene
        steps = []
        for index in (0, 1):
            qs = [r[key] for r in records if r["detection_index"] == index]
            steps += [_angle(p, q) for p, q in zip(qs, qs[1:])]
        return float(np.median(steps))

    assert jitter(smooth, "quaternion") < 0.5 * jitter(plain, "quaternion")


def test_min_confidence_hides_estimates_and_counts_them(setup, tmp_path):
    root, model, _, bag = setup
    summary, records = _run(bag, tmp_path / "hidden", model, _params(tmp_path / "hide.yaml", min_confidence=0.99))
    assert summary["refine"]["low_confidence"] == len(records) == 2 * FRAMES
    assert summary["objects"]["status"] == {"low_confidence": 2 * FRAMES}
    assert all(r["quaternion"] is None and r["raw_quaternion"] is not None for r in records)
    with BagReader(tmp_path / "hidden" / "bag") as reader:
        poses = [m.msg for m in reader.messages(["/starmap_node/poses"])]
        assert "/starmap_node/pose" not in reader.topics or reader.topics["/starmap_node/pose"].count == 0
    assert all((p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) == (0.0, 0.0, 0.0, 0.0)
               for array in poses for p in array.poses)


def test_without_a_confidence_model_scores_fall_back_and_a_bad_path_is_named(setup, tmp_path):
    root, _, _, bag = setup
    bare = tiny_model(tmp_path)  # no JSON beside it
    summary, records = _run(bag, tmp_path / "bare", bare)
    assert summary["refine"]["confidence_model"] is None and "no confidence model" in summary["refine"]["note"]
    assert all(r["confidence"] is None and r["rotation_covariance"] is None and r["track_id"] is not None
               for r in records)
    with pytest.raises(BagError, match="confidence_path"):
        _run(bag, tmp_path / "bad", bare, _params(tmp_path / "bad.yaml", confidence_path=str(tmp_path / "x.json")))
