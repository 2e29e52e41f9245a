"""Property-based fuzzing of the synchroniser, the frame slot, the settings and the pipeline.

The conversions have their own files (test_fuzz_images.py, test_fuzz_clouds.py); the machinery and the two
profiles (a derandomised CI run and a ``long`` run) are in fuzz_support.py.
"""

from __future__ import annotations

import functools
import os
import sys

import numpy as np
import pytest
from hypothesis import strategies as st

from starmap_ros.core.boxes import DROP_REASONS
from starmap_ros.ros.parameters import PARAMETERS, NodeSettings
from starmap_ros.runtime.frame_slot import LatestFrameSlot
from starmap_ros.runtime.pipeline import DecodeConfig, StarMapPipeline
from starmap_ros.runtime.results import STATUS_DEGENERATE, STATUS_OK, STATUS_TOO_FEW
from starmap_ros.runtime.stamp_sync import SYNC_DROP_REASONS, StampSynchronizer
from test.reliability.fuzz_support import FLOATS, _always, fuzz_pair


@st.composite
def sync_runs(draw):
    slop = draw(st.sampled_from([0.0, 0.003, 0.02]))
    queue = draw(st.integers(1, 5))
    reset_after = draw(st.sampled_from([None, 0.05, 1.0]))
    stamp_ms = st.one_of(st.integers(0, 60), st.integers(0, 5000))
    ops = draw(st.lists(st.tuples(st.booleans(), stamp_ms), max_size=40))
    return slop, queue, reset_after, ops


def check_sync(run) -> None:
    slop, queue, reset_after, ops = run
    sync = StampSynchronizer(slop, queue, reset_after_s=reset_after)
    added, last_image = {"image": 0, "detections": 0}, -1
    for is_image, stamp_ms in ops:
        stamp = stamp_ms * 1_000_000
        added["image" if is_image else "detections"] += 1
        pairs = sync.add_image(stamp, "i") if is_image else sync.add_detections(stamp, "d")
        for pair in pairs:
            assert pair.image == "i" and pair.detections == "d"
            assert pair.stamp_ns > last_image or sync.resets, "matched images must move forward"
            last_image = pair.stamp_ns
    counters, (images, detections) = sync.counters(), sync.pending()
    assert set(counters) == set(SYNC_DROP_REASONS) | {"matched"}
    for kind, pending in (("image", images), ("detections", detections)):
        dropped = sum(v for k, v in counters.items() if k.startswith(kind + "_"))
        assert added[kind] == counters["matched"] + dropped + pending, (kind, counters, pending)


test_sync_fuzz, test_sync_fuzz_long = fuzz_pair(sync_runs(), check_sync)


def check_slot(ops) -> None:
    slot, taken = LatestFrameSlot(), 0
    for put in ops:
        if put:
            slot.put(object())
        else:
            taken += slot.take() is not None
    waiting = slot.take() is not None
    assert slot.accepted == taken + slot.dropped + waiting


test_slot_fuzz, test_slot_fuzz_long = fuzz_pair(st.lists(st.booleans(), max_size=50), check_slot)


# --- settings -----------------------------------------------------------------------------------------------
VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 5000),
    FLOATS,
    st.text(max_size=10),
    st.sampled_from(["depth", "pnp", "box_table", "none", "car=1.5", "a,b", "fp32", "int8"]),
)


@st.composite
def settings_changes(draw):
    names = [p.name for p in PARAMETERS]
    return {draw(st.sampled_from(names)): draw(VALUES) for _ in range(draw(st.integers(1, 4)))}


@st.composite
def valid_settings_changes(draw):
    """Changes that keep every value inside its declared range or choices (and of the declared type)."""
    bounded = [p for p in PARAMETERS if p.limits is not None or p.choices is not None]
    changes = {}
    for spec in draw(st.lists(st.sampled_from(bounded), min_size=1, max_size=4, unique_by=lambda p: p.name)):
        if spec.choices is not None:
            changes[spec.name] = draw(st.sampled_from(spec.choices))
        elif isinstance(spec.default, float):
            changes[spec.name] = draw(st.floats(*map(float, spec.limits)))
        else:
            changes[spec.name] = draw(st.integers(*spec.limits))
    return changes, True


def check_settings(example) -> bool:
    changes, valid = example
    values = {p.name: p.default for p in PARAMETERS}
    values.update(changes)
    try:
        settings_ = NodeSettings.from_values(values)
    except ValueError as error:
        assert not valid, f"valid changes {changes} rejected: {error}"
        return False
    settings_.decode_config()
    assert all(getattr(settings_, name) == value for name, value in changes.items())
    return True


test_settings_fuzz, test_settings_fuzz_long = fuzz_pair(
    st.one_of(valid_settings_changes(), settings_changes().map(lambda c: (c, False))), check_settings, 0.15
)


# --- the pipeline -------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _session():
    import tempfile

    from starmap_ros.runtime.session import StarMapSession
    from starmap_ros.tools.tiny_model import write_tiny_model

    folder = tempfile.mkdtemp(prefix="starmap_fuzz_")
    return StarMapSession(write_tiny_model(os.path.join(folder, "tiny.onnx")), threads=1)


class RandomRunner:
    """A model stand-in that returns arbitrary float values (NaN, inf, huge) of the right shape."""

    def __init__(self, spec, values: np.ndarray):
        self.spec, self.values = spec, values

    def run(self, batch):
        g = self.spec.output_size
        out = np.resize(self.values, (len(batch), 5, g, g)).astype(np.float32)
        return out


@st.composite
def pipeline_frames(draw):
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 255, (draw(st.integers(1, 70)), draw(st.integers(1, 70)), 3), dtype=np.uint8)
    n = draw(st.integers(0, 5))
    boxes = np.array([[draw(FLOATS) for _ in range(4)] for _ in range(n)]).reshape(n, 4)
    if n and draw(st.booleans()):  # mostly sane boxes too, so that crops and decoding run
        boxes[:, :2] = rng.uniform(-10, 60, (n, 2))
        boxes[:, 2:] = boxes[:, :2] + rng.uniform(0.5, 60, (n, 2))
    config = DecodeConfig(
        peak_threshold=draw(st.floats(0, 1)),
        crop_scale=draw(st.floats(1, 4)),
        max_detections=draw(st.integers(1, 4)),
        min_box_size=draw(st.floats(0, 10)),
        solver=draw(st.sampled_from(["depth", "pnp"])),
        max_peaks=draw(st.one_of(st.none(), st.integers(1, 20))),
    )
    values = None
    if draw(st.booleans()):
        values = np.array(draw(st.lists(FLOATS, min_size=1, max_size=30)), np.float32)
    whole = draw(st.booleans()) and n == 0
    return image, None if whole else boxes, config, values


def check_pipeline(frame) -> None:
    image, boxes, config, values = frame
    runner = _session() if values is None else RandomRunner(_session().spec, values)
    result = StarMapPipeline(runner, class_names={"0": "box"}).process(image, boxes, config)
    assert len(result.objects) == (1 if boxes is None else len(boxes))
    known = {STATUS_OK, STATUS_TOO_FEW, STATUS_DEGENERATE} | {f"rejected_box:{r}" for r in DROP_REASONS}
    for obj in result.objects:
        assert obj.status in known
        assert np.all(np.isfinite(obj.keypoints_xy)) and np.all(np.isfinite(obj.keypoint_scores))
        if obj.has_estimate:
            assert np.all(np.isfinite(obj.quaternion)) and abs(np.linalg.norm(obj.quaternion) - 1) < 1e-6


test_pipeline_fuzz, test_pipeline_fuzz_long = fuzz_pair(pipeline_frames(), check_pipeline)


class _RejectingSettings:
    from_values = staticmethod(_always(ValueError))


def test_settings_fuzz_fails_when_settings_always_reject(monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "NodeSettings", _RejectingSettings)
    with pytest.raises(AssertionError):
        test_settings_fuzz()
