"""StarMapPipeline with camera intrinsics: perspective crops, orientations published in the real optical frame
(R_v applied), keypoints back in image pixels; the affine path unchanged without intrinsics.

The network is ``dot_oracle.DotOracle``: it reads the keypoint dots in each crop and answers exactly as an
ideal network trained on centred views would, so every figure below comes from pixels through the whole chain.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from starmap_ros.core.crop import crop_transform_for_box, warp_crop
from starmap_ros.core.geometry import (
    VIEW_TO_OPTICAL,
    quaternion_from_matrix,
    rot_x,
    rot_z,
    rotation_error,
    rotation_from_viewpoint,
)
from starmap_ros.core.intrinsics import ImageSizeError, PinholeIntrinsics
from starmap_ros.core.perspective import PerspectiveCropTransform
from starmap_ros.runtime.pipeline import DecodeConfig, StarMapPipeline
from test.runtime import dot_oracle as oracle_module
from test.runtime.dot_oracle import DotOracle, box_around, draw_dots, pose_points, project

WIDTH, HEIGHT = 960, 720
WIDE = PinholeIntrinsics.from_horizontal_fov(np.deg2rad(100.0), WIDTH, HEIGHT)  # fx = 402.8 px
DISTANCE = 10.0  # canonical units: the object (largest side 1) spans about 40 px at the image centre
# the object's orientation relative to its own line of sight (virtual optical frame)
SEEN = VIEW_TO_OPTICAL @ rotation_from_viewpoint(np.deg2rad(35.0), np.deg2rad(20.0), np.deg2rad(5.0))


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def direction(off_axis_deg: float, around_deg: float) -> np.ndarray:
    """Unit ray (optical frame) ``off_axis_deg`` from the optical axis, turned ``around_deg`` about it."""
    a, phi = np.deg2rad(off_axis_deg), np.deg2rad(around_deg)
    return np.array([np.sin(a) * np.cos(phi), np.sin(a) * np.sin(phi), np.cos(a)])


def pan_tilt_camera(ray: np.ndarray) -> np.ndarray:
    """Real -> virtual optical rotation built apart from the code under test: pan about the camera's y axis,
    then tilt about the panned x axis, until the optical axis lies on the unit ``ray``."""
    pan, tilt = np.arctan2(ray[0], ray[2]), np.arctan2(-ray[1], np.hypot(ray[0], ray[2]))
    return (rot_y(pan) @ rot_x(tilt)).T  # the columns of rot_y @ rot_x are the virtual axes, real coordinates


def render(placements, camera_matrix=None):
    """Image (HEIGHT, WIDTH, 3) with each (rotation_optical, translation) object's dots; and their boxes."""
    camera_matrix = WIDE.matrix() if camera_matrix is None else camera_matrix
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    boxes = []
    for rotation, translation in placements:
        pixels = project(camera_matrix, pose_points(rotation, translation))
        draw_dots(image, pixels)
        boxes.append(box_around(pixels))
    return image, boxes


def run(image, boxes, intrinsics=None, oracle=None):
    """The pipeline's FrameResult and the oracle (told each crop's focal length in crop px)."""
    oracle = oracle or DotOracle()
    # the closed-form depth fit: this oracle's depth is exact and its peaks sit on grid cells, the opposite of a
    # trained network's errors, for which the refinement down-weights depth
    pipeline = StarMapPipeline(oracle, DecodeConfig(depth_weight=1.0))
    transforms = pipeline.prepare_crops(image, boxes, intrinsics=intrinsics).transforms
    oracle.crop_focals = [WIDE.fx * oracle.spec.input_size / t.side for t in transforms]
    frame = pipeline.process(image, boxes, intrinsics=intrinsics)
    assert all(len(found) == len(oracle.keypoints) for found in oracle.found), "a dot went missing"
    return frame, oracle


OFF_AXIS = ((0.0, 0.0), (15.0, 200.0), (30.0, 30.0), (40.0, 300.0))  # (degrees off axis, direction about it)


def off_axis_scene():
    """Objects at 0, 15, 30 and 40 degrees off axis in the 100-degree camera, each seen along its own ray
    with the same orientation (so the ideal crops are the same); returns image, boxes, true orientations."""
    placements, truths = [], []
    for angle, around in OFF_AXIS:
        ray = direction(angle, around)
        truth = pan_tilt_camera(ray).T @ SEEN
        np.testing.assert_allclose(pan_tilt_camera(ray) @ ray, [0.0, 0.0, 1.0], atol=1e-12)
        placements.append((truth, DISTANCE * ray))
        truths.append(truth)
    image, boxes = render(placements)
    return image, boxes, truths


def errors_deg(frame, truths) -> np.ndarray:
    assert all(o.has_estimate for o in frame.objects)
    return np.rad2deg([rotation_error(o.rotation_optical, t) for o, t in zip(frame.objects, truths)])


def test_off_axis_error_is_independent_of_the_angle_with_perspective_crops():
    image, boxes, truths = off_axis_scene()
    perspective = errors_deg(run(image, boxes, WIDE)[0], truths)
    affine = errors_deg(run(image, boxes, None)[0], truths)
    assert perspective.max() < 1.0 and np.ptp(perspective) < 0.5, perspective
    # with the affine crop the error follows the off-axis angle: what the perspective crop removes
    assert np.all(np.diff(affine) > 5.0) and affine[-1] > 30.0, affine
    assert abs(affine[0] - perspective[0]) < 0.2  # on the axis both crops are the same crop


@pytest.mark.parametrize("roll_deg,pan_deg,tilt_deg", [(6.0, -28.0, 12.0), (0.0, -28.0, 0.0), (0.0, 20.0, -15.0)])
def test_turned_camera_gives_orientations_turned_by_the_same_rotation(roll_deg, pan_deg, tilt_deg):
    """Camera 2 is camera 1 turned by M (p_2 = M p_1): its image is the warp K M K^-1 of image 1, and each
    camera's detector box is the object's extent in its own image; the orientations published for the same
    object differ by M within 0.5 deg (issue 14's core property), each within 1 deg of the truth."""
    k = WIDE.matrix()
    ray = direction(10.0, 120.0)
    image1, boxes1 = render([(SEEN, DISTANCE * ray)])
    m = rot_z(np.deg2rad(roll_deg)) @ rot_y(np.deg2rad(pan_deg)) @ rot_x(np.deg2rad(tilt_deg))
    image2 = cv2.warpPerspective(image1, k @ m @ np.linalg.inv(k), (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR)
    boxes2 = [box_around(project(k, pose_points(m @ SEEN, m @ (DISTANCE * ray))))]
    (obj1,), (obj2,) = run(image1, boxes1, WIDE)[0].objects, run(image2, boxes2, WIDE)[0].objects
    moved = np.hypot(boxes2[0][0] - boxes1[0][0], boxes2[0][1] - boxes1[0][1])
    assert moved > 100  # the object crossed the image
    assert np.rad2deg(rotation_error(obj2.rotation_optical, m @ obj1.rotation_optical)) < 0.5
    assert np.rad2deg(rotation_error(obj1.rotation_optical, SEEN)) < 1.0
    assert np.rad2deg(rotation_error(obj2.rotation_optical, m @ SEEN)) < 1.0


def test_perspective_result_fields_and_keypoints_in_image_pixels():
    image, boxes, truths = off_axis_scene()
    frame, oracle = run(image, boxes, WIDE)
    for obj in frame.objects:
        assert isinstance(obj.transform, PerspectiveCropTransform)
        np.testing.assert_allclose(obj.virtual_rotation, obj.transform.virtual_rotation)
        # rotation_view is the virtual camera's answer; rotation_optical is R_v^T applied to it
        np.testing.assert_allclose(obj.rotation_optical, obj.virtual_rotation.T @ VIEW_TO_OPTICAL @ obj.rotation_view,
                                   atol=1e-12)
        np.testing.assert_allclose(obj.quaternion, quaternion_from_matrix(obj.rotation_optical))
        assert obj.num_keypoints == len(oracle.keypoints)
    # keypoints go back to image pixels through the inverse homography: each lies on its dot (within the
    # output grid's quantisation: one cell is about 1.5 virtual px, stretched up to 1 / cos^2 40 deg in the image)
    obj = frame.objects[-1]
    k = WIDE.matrix()
    dots = project(k, pose_points(truths[-1], DISTANCE * direction(*OFF_AXIS[-1])))
    nearest = np.min(np.linalg.norm(obj.keypoints_xy[:, None] - dots[None], axis=2), axis=1)
    assert nearest.max() < 2.2 and np.median(nearest) < 1.3, nearest


def test_affine_path_is_unchanged_without_intrinsics():
    image, boxes, _ = off_axis_scene()
    oracle = DotOracle()
    pipeline = StarMapPipeline(oracle)
    prepared = pipeline.prepare_crops(image, boxes)
    crops = np.stack([warp_crop(image, crop_transform_for_box(b, 256, 1.5, image.shape)) for b in boxes])
    np.testing.assert_array_equal(prepared.batch, oracle.spec.normalize(crops))
    frame, _ = run(image, boxes, None)
    for obj in frame.objects:
        assert obj.virtual_rotation is None and obj.transform.virtual_rotation is None
        np.testing.assert_allclose(obj.rotation_optical, VIEW_TO_OPTICAL @ obj.rotation_view)


def test_intrinsics_forms_and_a_size_mismatch():
    image, boxes, truths = off_axis_scene()
    as_matrix = errors_deg(run(image, boxes[:2], WIDE.matrix())[0], truths[:2])  # a plain 3 x 3 K works too
    assert as_matrix.max() < 1.0
    with pytest.raises(ImageSizeError, match="960 x 720"):
        StarMapPipeline(DotOracle()).process(image[:, :800].copy(), boxes, intrinsics=WIDE)


def test_whole_image_mode_with_intrinsics_crops_the_image_centre():
    oracle = DotOracle(64, 16)
    oracle.crop_focals = [1.0]
    frame = StarMapPipeline(oracle).process(np.zeros((HEIGHT, WIDTH, 3), np.uint8), None, intrinsics=WIDE)
    (obj,) = frame.objects
    assert frame.whole_image and obj.status == "too_few_keypoints"
    np.testing.assert_allclose(obj.transform.virtual_rotation, np.eye(3), atol=1e-3)


def test_oracle_reads_only_pixels():
    """The oracle's dots move with the image: a shifted image gives shifted dots (it never sees the scene)."""
    image, boxes, _ = off_axis_scene()
    shifted = np.roll(image, 2, axis=1)
    _, a = run(image, boxes[:1], WIDE)
    _, b = run(shifted, boxes[:1], WIDE)
    moved = np.array([b.found[0][i] - a.found[0][i] for i in a.found[0]])
    assert np.all(moved[:, 0] > 3.0)  # 2 image px are about 6 crop px
    assert oracle_module.MIN_RED > 0
