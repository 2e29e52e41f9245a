"""The catalogue of bad inputs, part two: stamps and pairing, the model, the parameters.

Same method as test_bad_inputs.py (conftest.py's in-process node); docs/reliability.md lists every case.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest

from starmap_ros.ros.dds_env import dds_environment
from starmap_ros.ros.node_startup import StartupError
from starmap_ros.ros.parameters import PARAMETER_NAMES, SPECS, NodeSettings
from starmap_ros.runtime.pipeline import StarMapPipeline
from starmap_ros.runtime.session import ModelLoadError, StarMapSession
from starmap_ros.tools.tiny_model import write_tiny_model
from test.reliability import helpers
from test.reliability.conftest import DOMAIN_ID
from test.reliability.helpers import (
    GOOD_BOXES,
    InProcessNode,
    boxes_message,
    drop_delta,
    good_image,
    image_message,
)
from test.runtime.tiny_model import build_tiny_model


# --- stamps and pairing ------------------------------------------------------------------------------------
def test_stamp_checks_and_jump_reset_in_the_synchroniser():
    from starmap_ros.runtime.input_gate import stamp_problem
    from starmap_ros.runtime.stamp_sync import StampSynchronizer

    now = 1_700_000_000 * 10**9
    assert stamp_problem(0, now, 10.0) == "zero_stamp"
    assert stamp_problem(now + 11 * 10**9, now, 10.0) == "future_stamp"
    assert (
        stamp_problem(now + 9 * 10**9, now, 10.0) is None and stamp_problem(now - 10**15, now, 10.0) is None
    )
    assert stamp_problem(now, 0, 10.0) is None  # a sim clock that has not started yet
    sync = StampSynchronizer(0.0, 4, reset_after_s=2.0)
    assert len(sync.add_image(now, "a")) == 0 and len(sync.add_detections(now, "a")) == 1
    sync.add_image(now + 10**8, "queued")
    assert sync.add_image(now - 10**9, "late") == [] and sync.counters()["image_stale"] == 1  # 1 s: late
    assert sync.add_detections(now - 5 * 10**9, "b") == [] and sync.resets == 1  # 5 s back: a restart
    assert sync.counters()["image_reset"] == 1 and sync.pending() == (0, 1)
    assert len(sync.add_image(now - 5 * 10**9, "b")) == 1  # pairing goes on from the new stamps
    with pytest.raises(ValueError, match="reset_after_s"):
        StampSynchronizer(0.0, 4, reset_after_s=0.0)


def test_zero_stamps_are_dropped_with_a_warning_and_do_not_block_pairing(node):
    before = node.totals()
    after = node.feed(*node.good_pair(stamp_ns=0))
    assert drop_delta(before, after, "image_zero_stamp") == 1
    assert drop_delta(before, after, "detections_zero_stamp") == 1
    assert "header stamp is 0" in after["last_warning"]
    node.feed_good()


def test_far_future_stamps_are_dropped_and_do_not_poison_the_synchroniser(node):
    future = time.time_ns() + 3600 * 10**9
    before = node.totals()
    after = node.feed(*node.good_pair(stamp_ns=future))
    assert drop_delta(before, after, "image_future_stamp") == 1
    assert "ahead of this node's clock" in after["last_warning"]
    node.feed_good()  # with the future pair paired, every later frame would have been stale


def test_stamps_jumping_back_restart_the_pairing(node):
    node.feed_good()
    rewound = node.stamps.last - 60 * 10**9  # a bag started again from the beginning
    before = node.totals()
    after = node.feed(*node.good_pair(stamp_ns=rewound))
    assert after["frames_total"] == before["frames_total"] + 1
    assert "stamps jumped back by 60.0 s" in after["last_warning"]
    node.feed_good()  # stamps carry on from now


def test_a_late_message_within_the_jump_limit_is_counted_stale(node):
    node.feed_good()
    late = node.stamps.last - 10**9 // 2
    before = node.totals()
    after = node.feed(*node.good_pair(stamp_ns=late))
    assert drop_delta(before, after, "sync_image_stale") == 1 and drop_delta(
        before, after, "sync_detections_stale"
    )
    node.feed_good()


def test_images_without_detections_overflow_counted_and_warned(node):
    from starmap_ros.ros.diagnostics import level_and_message

    node.feed_good()
    before = node.totals()  # (this also starts a new diagnostics period)
    for _ in range(15):
        node.node._on_image(image_message(good_image(), node.stamps()))
    level, message = level_and_message(node.node._stats.snapshot(reset=False))
    assert level == "WARN" and "no frame was published" in message, message
    after = node.totals()
    assert drop_delta(before, after, "sync_image_overflow") == 5  # sync_queue_size 10
    assert after["frames_total"] == before["frames_total"]
    after = node.feed_good()  # its image overflows one more; the 9 older ones left can no longer match
    assert drop_delta(before, after, "sync_image_overflow") == 6
    assert drop_delta(before, after, "sync_image_unmatched") == 9  # 16 images = 1 frame + 6 + 9
    assert node.node._gate.pending() == (0, 0)


def test_detections_without_images_overflow_counted(node):
    node.feed_good()
    before = node.totals()
    for _ in range(14):
        node.feed(None, boxes_message(GOOD_BOXES, node.stamps()))
    after = node.totals()
    assert drop_delta(before, after, "sync_detections_overflow") == 4
    after = node.feed_good()  # its detections overflow one more, the 9 older ones are unmatched
    assert drop_delta(before, after, "sync_detections_overflow") == 5
    assert drop_delta(before, after, "sync_detections_unmatched") == 9  # 15 sets = 1 matched + 5 + 9
    assert node.node._gate.pending() == (0, 0)


# --- the model ---------------------------------------------------------------------------------------------
def _text_file(path):
    path.write_text("this is not an ONNX model\n")
    return path


def _empty_file(path):
    path.write_bytes(b"")
    return path


def _truncated_onnx(path):
    full = write_tiny_model(path.with_suffix(".full.onnx")).read_bytes()
    path.write_bytes(full[: len(full) // 2])
    return path


BAD_MODELS = {  # case: (write the file at path -> path, text of the error)
    "missing_file": (lambda p: p, "does not exist"),
    "directory": (lambda p: (p.mkdir(), p)[1], "is a directory"),
    "not_onnx": (_text_file, "could not be loaded as an ONNX model"),
    "empty_file": (_empty_file, "could not be loaded as an ONNX model"),
    "truncated_onnx": (_truncated_onnx, "could not be loaded as an ONNX model"),
    "wrong_input_name": (
        lambda p: build_tiny_model(p, input_name="input"),
        "expected one input named 'image'",
    ),
    "wrong_output_name": (
        lambda p: build_tiny_model(p, output_name="heatmaps"),
        "expected an output named 'starmap'",
    ),
    "two_inputs": (helpers.two_input_model, "expected one input named 'image'"),
    "uint8_input": (helpers.uint8_input_model, "must be float32"),
    "four_output_channels": (helpers.four_channel_model, "axis 1 is 4, expected 5"),
    "no_metadata": (lambda p: build_tiny_model(p, with_metadata=False), "lacks valid StarMap metadata"),
    "metadata_disagrees_with_graph": (lambda p: build_tiny_model(p, metadata_output_size=8), "expected 8"),
    "nan_output_at_load": (helpers.nan_always_model, "NaN or inf"),
}


@pytest.mark.parametrize("case", sorted(BAD_MODELS))
def test_bad_model_is_refused_at_start_with_the_reason(tmp_path, case):
    write, text = BAD_MODELS[case]
    path = write(tmp_path / f"{case}.onnx")
    if path.is_file():  # the loader names the problem itself (the node adds the parameter)
        with pytest.raises(ModelLoadError, match=str(path)):
            StarMapSession(path, threads=1)
    with pytest.raises(StartupError, match="cannot load the model") as refused:
        InProcessNode(DOMAIN_ID, path)
    assert text in str(refused.value) and str(path) in str(refused.value)


def test_model_producing_nan_at_run_time_is_an_error_and_the_node_goes_on(tmp_path, node):
    model = helpers.nan_when_bright_model(tmp_path / "nan_when_bright.onnx")
    pipeline = StarMapPipeline(StarMapSession(model, threads=1))
    frame = pipeline.process(good_image(), GOOD_BOXES)
    assert frame.non_finite_crops == 2 and all(np.isfinite(o.keypoint_scores).all() for o in frame.objects)
    dark = pipeline.process(np.zeros_like(good_image()), GOOD_BOXES)
    assert dark.non_finite_crops == 0
    broken = InProcessNode(DOMAIN_ID, model)
    try:
        before = broken.totals()
        after = broken.feed(*broken.good_pair())
        assert after["frames_total"] == before["frames_total"] + 1  # published with what was finite
        assert (
            after["errors_total"] == before["errors_total"] + 1
            and "NaN or inf for 2 of 2" in after["last_error"]
        )
        broken.feed_good()
    finally:
        broken.close()


# --- parameters --------------------------------------------------------------------------------------------
def _defaults() -> dict:
    return {spec.name: spec.default for spec in SPECS.values()}


BAD_SETTINGS = {  # case: (changes, text of the ValueError)
    "float_out_of_range": ({"peak_threshold": 1.5}, "outside [0.0, 1.0]"),
    "nan_float": ({"sync_slop": math.nan}, "outside"),
    "int_out_of_range": ({"max_detections": 0}, "outside [1, 200]"),
    "float_for_int": ({"max_detections": 2.5}, "must be a int"),
    "bool_for_int": ({"threads": True}, "must be a int"),
    "string_for_float": ({"crop_scale": "big"}, "must be a float"),
    "bad_choice": ({"solver": "ransac"}, "must be one of ['depth', 'pnp']"),
    "bad_object_sizes": ({"object_sizes": "car=-1"}, "object_sizes entry 'car=-1'"),
}


@pytest.mark.parametrize("case", sorted(BAD_SETTINGS))
def test_bad_settings_are_rejected_with_the_reason(case):
    changes, text = BAD_SETTINGS[case]
    with pytest.raises(ValueError) as rejected:
        NodeSettings.from_values({**_defaults(), **changes})
    assert text in str(rejected.value)
    assert NodeSettings.from_values(_defaults()).peak_threshold == SPECS["peak_threshold"].default
    assert set(_defaults()) == set(PARAMETER_NAMES)


STARTUP_PARAMETERS = {  # case: (override, texts of the StartupError)
    "out_of_range": ({"peak_threshold": 3.0}, ["peak_threshold", "out of range"]),
    "int_for_double": ({"crop_scale": 2}, ["crop_scale", "decimal point"]),
    "string_for_int": ({"max_detections": "many"}, ["max_detections", "declared type"]),
    "bad_choice": ({"detections_type": "yolo"}, ["detections_type", "must be one of"]),
    "bad_object_sizes": ({"object_sizes": "car"}, ["object_sizes entry 'car'"]),
}


@pytest.mark.parametrize("case", sorted(STARTUP_PARAMETERS))
def test_bad_parameter_at_start_up_is_refused_with_the_reason(model, case):
    override, texts = STARTUP_PARAMETERS[case]
    with pytest.raises(StartupError) as refused:
        InProcessNode(DOMAIN_ID, model, **override)
    assert all(t in str(refused.value) for t in texts), str(refused.value)


RUNTIME_PARAMETERS = {  # case: (name, value, text of the rejection reason)
    "out_of_range": ("peak_threshold", 5.0, "out of range"),
    "wrong_type": ("peak_threshold", "high", "Wrong parameter type"),
    "read_only": ("model_path", "/elsewhere.onnx", "read-only"),
    "bad_choice": ("solver", "ransac", "must be one of"),
    "bad_object_sizes": ("object_sizes", "car=-1", "object_sizes entry"),
}


@pytest.mark.parametrize("case", sorted(RUNTIME_PARAMETERS))
def test_bad_parameter_at_run_time_is_rejected_and_the_old_value_kept(node, case):
    from rclpy.parameter import Parameter

    name, value, text = RUNTIME_PARAMETERS[case]
    old = getattr(node.node._settings, name)
    result = node.node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful and text in result.reason, result.reason
    assert getattr(node.node._settings, name) == old
    node.feed_good()


def test_unknown_parameter_name_is_warned_about(model, capfd):
    typo = InProcessNode(DOMAIN_ID, model, peak_treshold=0.3)
    try:
        assert typo.node._settings.peak_threshold == SPECS["peak_threshold"].default
    finally:
        typo.close()
    assert "ignoring unknown parameter(s) ['peak_treshold']" in capfd.readouterr().err


PARAMS_FILES = {  # case: (file text or None for a missing file, text of the error)
    "malformed_yaml": ("/**/starmap_node:\n  ros__parameters:\n    peak_threshold: [0.1\n", "near line"),
    "not_the_ros_layout": (
        "starmap_node:\n  ros__parameters:\n    - 1\n    - 2\n",
        "Cannot have a value before",
    ),
    "missing_file": (None, "Error opening YAML file"),
}


@pytest.mark.parametrize("case", sorted(PARAMS_FILES))
def test_bad_params_file_is_refused_without_a_traceback(tmp_path, case):
    text, expected = PARAMS_FILES[case]
    path = tmp_path / "params.yaml"
    if text is not None:
        path.write_text(text)
    result = subprocess.run(
        [sys.executable, "-m", "starmap_ros.ros.node", "--ros-args", "--params-file", str(path)],
        env=dds_environment(DOMAIN_ID, profile=False),
        capture_output=True,
        text=True,
        timeout=60,
    )
    output = result.stdout + result.stderr
    assert result.returncode == 1, output
    assert "starmap_node cannot start: bad ROS arguments" in output and expected in output, output
    assert "Traceback" not in output, output
