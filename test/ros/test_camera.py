"""ros.camera (CameraInfo -> intrinsics, the frame's crop choice) and ros.tf_messages (per-object TF frames)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from starmap_ros.core.boxes import Boxes
from starmap_ros.core.intrinsics import IntrinsicsError
from starmap_ros.ros.camera import MISSING, CameraSource, intrinsics_from_camera_info
from starmap_ros.ros.tf_messages import object_frame_id, object_transforms
from starmap_ros.runtime.pipeline import StarMapPipeline
from starmap_ros.tools.node_driver import blob_image
from starmap_ros.tools.tiny_model import write_tiny_model

SHAPE = (60, 80, 3)


def camera_info(k=(50.0, 0.0, 39.5, 0.0, 50.0, 29.5, 0.0, 0.0, 1.0), model="plumb_bob", d=(0.0,) * 5,
                width=80, height=60):
    return CameraInfo(k=list(k), distortion_model=model, d=list(d), width=width, height=height)


def test_valid_camera_info_gives_calibrated_perspective_intrinsics():
    choice = CameraSource(True).for_image(SHAPE)
    assert choice.fallback == MISSING and not choice.perspective  # nothing received yet
    source = CameraSource(True)
    source.update(camera_info(d=(0.1, 0.0, 0.0, 0.0, 0.0)))
    choice = source.for_image(SHAPE)
    assert choice.perspective and choice.fallback is None and choice.camera.calibrated
    assert (choice.intrinsics.fx, choice.intrinsics.cy, choice.intrinsics.distortion[0]) == (50.0, 29.5, 0.1)
    assert intrinsics_from_camera_info(camera_info(model="", d=())).distortion == ()  # empty = none


@pytest.mark.parametrize("info,reason,text", [
    (camera_info(k=(0.0,) * 9), "bad_focal_length", "no positive focal lengths"),
    (camera_info(k=(math.nan, 0, 39.5, 0, 50, 29.5, 0, 0, 1)), "non_finite", "finite"),
    (camera_info(model="equidistant", d=(0.1, 0, 0, 0)), "unknown_distortion_model", "equidistant"),
    (camera_info(width=640, height=480), "size_mismatch", "640 x 480"),
])
def test_bad_camera_info_falls_back_to_the_affine_crop_with_a_named_reason(info, reason, text):
    with pytest.raises(IntrinsicsError, match="camera_info rejected"):
        intrinsics_from_camera_info(info, SHAPE)
    source = CameraSource(True, assumed_hfov_deg=90.0)  # a bad calibration is never hidden by the assumption
    source.update(info)
    choice = source.for_image(SHAPE)
    assert choice.fallback == reason and not choice.perspective and text in choice.error
    assert not choice.camera.calibrated and choice.camera.fx == SHAPE[1]


def test_assumed_field_of_view_gives_uncalibrated_perspective_crops():
    choice = CameraSource(False, assumed_hfov_deg=90.0).for_image(SHAPE)
    assert choice.perspective and choice.fallback is None and not choice.camera.calibrated
    assert choice.intrinsics.fx == pytest.approx(40.0)  # half width / tan(45 deg)
    assert not CameraSource(False).for_image(SHAPE).perspective  # 0 = off: affine
    with pytest.raises(ValueError, match="assumed_hfov_deg"):
        CameraSource(False, assumed_hfov_deg=180.0)


def test_one_tf_frame_per_estimated_object_named_by_id_or_index(tmp_path):
    pipeline = StarMapPipeline(_session(tmp_path))
    boxes = Boxes([[4, 4, 36, 36], [40, 10, 76, 46]], [0.9, 0.8], ("box", "box"), ("car 7", ""))
    frame = pipeline.process(blob_image(60, 80, boxes.xyxy), boxes)
    estimated = [o for o in frame.objects if o.has_estimate]
    assert estimated, "the tiny model should estimate at least one orientation here"
    header = Header(frame_id="cam_optical")
    source = CameraSource(False).for_image(SHAPE)
    transforms = object_transforms(frame, boxes, header, source.camera, "sm_")
    names = {0: "sm_box_car_7", 1: "sm_box_1"}
    assert [t.child_frame_id for t in transforms] == [names[o.detection_index] for o in estimated]
    for t, obj in zip(transforms, estimated):
        assert t.header.frame_id == "cam_optical" and t.transform.translation.z == pytest.approx(1.0)
        q = t.transform.rotation
        np.testing.assert_allclose([q.x, q.y, q.z, q.w], obj.quaternion)
    assert object_frame_id("", "", "", 3) == "object_3"


def _session(tmp_path):
    from starmap_ros.runtime.session import StarMapSession

    return StarMapSession(write_tiny_model(tmp_path / "tiny.onnx"), threads=1)
