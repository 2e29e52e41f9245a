"""The refiner's parameters (issue 17) and how the node's outputs show its results: RefineConfig from the
parameters, named range errors, the shared frame_refiner, the debug-image label, the diagnostics values."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from starmap_ros.core.geometry import rotation_from_viewpoint, view_to_optical
from starmap_ros.ros.diagnostics import NodeStats, key_values
from starmap_ros.ros.parameters import PARAMETERS, NodeSettings, frame_refiner
from starmap_ros.ros.result_messages import debug_label, draw_debug_image
from starmap_ros.runtime.package_files import find_package_file
from starmap_ros.runtime.results import FrameResult, FrameTiming, ObjectResult


def defaults() -> NodeSettings:
    return NodeSettings.from_values({p.name: p.default for p in PARAMETERS})


def test_refine_config_follows_the_parameters_in_their_units():
    settings = defaults()
    config = settings.refine_config()
    assert config.temporal_filter == "none" and config.min_confidence == 0.0
    changed = settings.with_values({"temporal_filter": "so3", "min_confidence": 0.4, "track_timeout": 2.5,
                                    "filter_gain": 0.25, "filter_gate_deg": 45.0, "filter_jump_frames": 5,
                                    "filter_follow_deg": 12.0, "filter_velocity_gain": 0.1})
    config = changed.refine_config()
    assert (config.temporal_filter, config.min_confidence) == ("so3", 0.4)
    assert config.filter.gate_angle == pytest.approx(math.pi / 4)  # degrees in YAML, radians in the filter
    assert (config.filter.gain, config.filter.jump_frames, config.filter.track_timeout) == (0.25, 5, 2.5)
    assert config.filter.follow_angle == pytest.approx(math.radians(12.0)) and config.filter.velocity_gain == 0.1
    assert changed.with_values({"filter_follow_deg": 0.0}).refine_config().filter.follow_angle is None  # 0 = off


@pytest.mark.parametrize("name, value", [("min_confidence", 1.5), ("track_timeout", 0.0), ("filter_gain", 0.0),
                                         ("filter_gate_deg", 200.0), ("filter_jump_frames", 0),
                                         ("filter_follow_deg", -1.0), ("filter_velocity_gain", 1.0),
                                         ("temporal_filter", "kalman")])
def test_bad_refine_parameters_are_named(name, value):
    with pytest.raises(ValueError, match=name):
        defaults().with_values({name: value})


def test_frame_refiner_uses_the_json_beside_the_model_or_the_named_one(tmp_path):
    model = tmp_path / "m.onnx"
    model.write_bytes(b"")  # only its name matters here
    assert frame_refiner(defaults(), model).source is None
    shutil.copy(find_package_file("models/starmap_default.confidence.json"), tmp_path / "m.confidence.json")
    refiner = frame_refiner(defaults(), model)
    assert refiner.source == tmp_path / "m.confidence.json" and refiner.model is not None
    with pytest.raises(ValueError, match="confidence_path"):
        frame_refiner(defaults().with_values({"confidence_path": str(tmp_path / "missing.json")}), model)


def _object(confidence, track_id, status="ok"):
    rotation = view_to_optical(rotation_from_viewpoint(0.3, 0.2, 0.0))
    return ObjectResult(0, np.array([10.0, 10.0, 60.0, 60.0]), "box", "box", 0.9, status,
                        np.array([[20.0, 20.0], [40.0, 30.0], [30.0, 50.0]]), np.ones(3), np.full(3, -1),
                        np.zeros((3, 3)), np.zeros(3), rotation_optical=rotation if status == "ok" else None,
                        confidence=confidence, track_id=track_id)


def test_debug_image_label_shows_confidence_and_track():
    assert debug_label(_object(0.834, 7)) == "0:box ok c=0.83 t7"
    assert debug_label(_object(None, None)) == "0:box ok"
    hidden = debug_label(_object(0.12, 2, "low_confidence"))
    assert "low_confidence" in hidden and "c=0.12" in hidden
    image = np.zeros((80, 80, 3), np.uint8)
    frame = FrameResult([_object(0.834, 7)], {}, FrameTiming(), image.shape[:2])
    plain = draw_debug_image(image, FrameResult([_object(None, None)], {}, FrameTiming(), (80, 80)))
    assert not np.array_equal(draw_debug_image(image, frame), plain)  # the label's text is drawn


def test_diagnostics_count_low_confidence_and_name_the_confidence_model():
    stats = NodeStats()
    stats.frame(objects=3, estimates=1, inference_ms=5.0, latency_ms=9.0, low_confidence=2)
    stats.frame(objects=3, estimates=2, inference_ms=5.0, latency_ms=9.0, low_confidence=1)
    snap = stats.snapshot()
    assert snap["low_confidence"] == 3 and snap["low_confidence_total"] == 3
    snap.update(confidence_model="/m/x.confidence.json", temporal_filter="so3")
    values = dict(key_values(snap))
    assert values["low_confidence_total"] == "3"
    assert values["confidence_model"] == "/m/x.confidence.json" and values["temporal_filter"] == "so3"
    assert stats.snapshot()["low_confidence"] == 0 and stats.snapshot()["low_confidence_total"] == 3
