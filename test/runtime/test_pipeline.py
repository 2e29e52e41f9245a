"""StarMapPipeline on the tiny model: keypoints land on painted blobs, a planar layout gives the identity
view; statuses, rejected boxes, ids, batching, re-decoding cached outputs; results -> messages."""

from __future__ import annotations

import numpy as np
import pytest

from starmap_ros.core.boxes import Boxes
from starmap_ros.core.crop import crop_transform_for_box, warp_crop
from starmap_ros.core.decode import decode
from starmap_ros.runtime.model_spec import IMAGENET_STD
from starmap_ros.runtime.pipeline import DecodeConfig, StarMapPipeline
from starmap_ros.runtime.session import StarMapSession
from test.runtime.tiny_model import build_tiny_model, tiny_model_reference

S, G, CELL = 64, 16, 4
# starmap = normalised red; canview = (normalised green, normalised blue scaled to green's units, 0); depth 0.
PLANAR_WEIGHTS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, IMAGENET_STD[2] / IMAGENET_STD[1]], [0, 0, 0],
                           [0, 0, 0]])
# Blobs at grid cells (col, row): a non-collinear layout.
CELLS = [(3, 2), (12, 3), (7, 8), (4, 13), (13, 12)]


@pytest.fixture(scope="module")
def planar_session(tmp_path_factory):
    path = build_tiny_model(tmp_path_factory.mktemp("m") / "planar.onnx", S, G, weights=PLANAR_WEIGHTS)
    return StarMapSession(path, threads=1)


def paint_blobs(image, origin, cells, colour_of=None):
    """Paint one 4x4 blob per grid cell of a crop whose pixel (0, 0) is image pixel ``origin`` (x, y).

    Green encodes the column and blue the row so that canview follows the layout (see PLANAR_WEIGHTS).
    Returns the blob centres in image pixels (N, 2)."""
    centres = []
    for col, row in cells:
        x0, y0 = origin[0] + col * CELL, origin[1] + row * CELL
        colour = colour_of(col, row) if colour_of else (255, 40 + 12 * col, 220 - 12 * row)
        image[y0:y0 + CELL, x0:x0 + CELL] = colour
        centres.append((x0 + 1.5, y0 + 1.5))
    return np.array(centres)


def exact_box(origin):
    """A box whose crop at scale 1 is the S x S image region at ``origin`` (crop px = image px - origin)."""
    return [origin[0] - 0.5, origin[1] - 0.5, origin[0] + S - 0.5, origin[1] + S - 0.5]


EXACT = DecodeConfig(crop_scale=1.0, peak_threshold=0.5)


def test_keypoints_on_blobs_and_identity_viewpoint(planar_session):
    image = np.zeros((100, 140, 3), np.uint8)
    origin = (30, 20)
    centres = paint_blobs(image, origin, CELLS)
    frame = StarMapPipeline(planar_session, EXACT).process(image, [exact_box(origin)])
    (obj,) = frame.objects
    assert obj.status == "ok" and obj.has_estimate and obj.num_keypoints == len(CELLS)
    order = np.lexsort((obj.keypoints_xy[:, 0], obj.keypoints_xy[:, 1]))
    expected = centres[np.lexsort((centres[:, 0], centres[:, 1]))]
    np.testing.assert_allclose(obj.keypoints_xy[order], expected, atol=1e-6)
    # canview grows with column (x) and falls with row (y up): the canonical frame is the view frame.
    np.testing.assert_allclose(obj.rotation_view, np.eye(3), atol=1e-5)
    np.testing.assert_allclose(obj.rotation_optical, np.diag([1.0, -1.0, -1.0]), atol=1e-5)  # REP 103 flip
    # diag(1, -1, -1) is half a turn about x: the quaternion (x, y, z, w) = (+-1, 0, 0, 0)
    np.testing.assert_allclose(np.abs(obj.quaternion), [1.0, 0.0, 0.0, 0.0], atol=1e-5)
    assert obj.scale > 0 and obj.residual < 1e-5
    assert frame.num_estimates == 1 and frame.timing.model_ms > 0
    assert frame.timing.total_ms >= frame.timing.model_ms


def test_pnp_solver_agrees_on_the_planar_layout(planar_session):
    image = np.zeros((80, 80, 3), np.uint8)
    paint_blobs(image, (8, 8), CELLS)
    pipeline = StarMapPipeline(planar_session, EXACT.with_changes(solver="pnp"))
    frame = pipeline.process(image, [exact_box((8, 8))])
    np.testing.assert_allclose(frame.objects[0].rotation_view, np.eye(3), atol=1e-5)


def test_matches_the_manual_chain_at_crop_scale_1_5(tmp_path):
    session = StarMapSession(build_tiny_model(tmp_path / "t.onnx", S, G), threads=1)
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (90, 120, 3), dtype=np.uint8)
    box = [20.0, 15.0, 70.0, 60.0]
    cfg = DecodeConfig(peak_threshold=0.3)
    obj = StarMapPipeline(session, cfg).process(image, [box]).objects[0]
    transform = crop_transform_for_box(box, S, 1.5, image.shape)
    crop = warp_crop(image, transform)
    output = tiny_model_reference(session.spec.normalize(crop[None]), G)[0]
    keypoints = decode(output, 0.3)
    assert obj.num_keypoints == len(keypoints) > 3
    np.testing.assert_allclose(obj.keypoints_xy, transform.grid_to_image(keypoints.grid_xy, G), atol=1e-6)
    np.testing.assert_allclose(obj.keypoint_scores, keypoints.scores, atol=1e-5)
    np.testing.assert_allclose(obj.canview, keypoints.canview, atol=1e-5)


def test_statuses_too_few_and_degenerate(planar_session):
    image = np.zeros((70, 200, 3), np.uint8)
    paint_blobs(image, (2, 2), [(5, 5), (9, 9)])  # two peaks only
    same_colour = lambda c, r: (255, 100, 100)  # noqa: E731 - every peak gets the same canview
    paint_blobs(image, (70, 2), [(2, 2), (8, 3), (12, 10)], colour_of=same_colour)
    frame = StarMapPipeline(planar_session, EXACT).process(image, [exact_box((2, 2)), exact_box((70, 2))])
    assert [o.status for o in frame.objects] == ["too_few_keypoints", "degenerate"]
    assert frame.objects[0].num_keypoints == 2 and frame.objects[1].num_keypoints == 3
    assert all(o.quaternion is None and o.rotation_optical is None for o in frame.objects)


def test_rejected_boxes_keep_detection_order_and_reasons(planar_session):
    image = np.zeros((100, 140, 3), np.uint8)
    paint_blobs(image, (30, 20), CELLS)
    boxes = Boxes(np.array([[0, 0, 2, 2], exact_box((30, 20)), [500, 500, 600, 600], [5, 5, 4, 9],
                            [np.nan, 0, 10, 10]], float), np.ones(5), ("a", "b", "c", "d", "e"))
    frame = StarMapPipeline(planar_session, EXACT).process(image, boxes)
    statuses = [o.status for o in frame.objects]
    assert [o.detection_index for o in frame.objects] == [0, 1, 2, 3, 4]
    assert statuses == ["rejected_box:too_small", "ok", "rejected_box:outside_image",
                        "rejected_box:non_positive_size", "rejected_box:non_finite"]
    assert frame.dropped["too_small"] == 1 and frame.dropped["outside_image"] == 1
    assert frame.objects[0].num_keypoints == 0 and frame.objects[0].class_id == "a"


def test_max_detections_keeps_the_highest_scores(planar_session):
    image = np.zeros((64, 64, 3), np.uint8)
    boxes = Boxes(np.array([[0, 0, 30, 30]] * 3, float), np.array([0.2, 0.9, 0.5]), ("x",) * 3)
    frame = StarMapPipeline(planar_session, EXACT.with_changes(max_detections=2)).process(image, boxes)
    assert [o.status for o in frame.objects] == ["rejected_box:over_max_detections", "too_few_keypoints",
                                                 "too_few_keypoints"]
    assert frame.dropped["over_max_detections"] == 1


def test_keypoint_ids_from_model_templates_and_class_names(planar_session):
    image = np.zeros((80, 80, 3), np.uint8)
    paint_blobs(image, (8, 8), CELLS)
    boxes = Boxes(np.array([exact_box((8, 8))] * 3), np.ones(3), ("box", "7", "chair"))
    pipeline = StarMapPipeline(planar_session, EXACT, class_names={"7": "box"})
    known, mapped, unknown = pipeline.process(image, boxes).objects
    template = pipeline.templates["box"].points
    nearest = np.argmin(np.linalg.norm(known.canview[:, None] - template[None], axis=2), axis=1)
    np.testing.assert_array_equal(known.keypoint_ids, nearest)
    np.testing.assert_array_equal(mapped.keypoint_ids, nearest)
    assert mapped.category == "box" and unknown.category == "chair"
    assert (unknown.keypoint_ids == -1).all() and unknown.num_keypoints == len(CELLS)
    # the confidence's template features read each keypoint's nearest template point; none without a template
    np.testing.assert_array_equal(known.template_points, template[nearest])
    assert unknown.template_points is None
    cut = StarMapPipeline(planar_session, EXACT.with_changes(keypoint_id_max_distance=1e-3))
    cut_object = cut.process(image, boxes.subset([0])).objects[0]
    assert (cut_object.keypoint_ids == -1).all()
    np.testing.assert_array_equal(cut_object.template_points, template[nearest])  # no cut-off for the features


def test_whole_image_mode_and_max_peaks(planar_session):
    image = np.zeros((S, S, 3), np.uint8)
    paint_blobs(image, (0, 0), CELLS)
    pipeline = StarMapPipeline(planar_session, EXACT)
    frame = pipeline.process(image, None)
    assert frame.whole_image and len(frame.objects) == 1 and frame.objects[0].status == "ok"
    np.testing.assert_allclose(frame.objects[0].box, [-0.5, -0.5, S - 0.5, S - 0.5])
    limited = pipeline.process(image, None, EXACT.with_changes(max_peaks=2)).objects[0]
    assert limited.num_keypoints == 2 and limited.status == "too_few_keypoints"


class CountingRunner:
    def __init__(self, session):
        self.session, self.spec, self.batches = session, session.spec, []

    def run(self, batch):
        self.batches.append(batch.shape[0])
        return self.session.run(batch)


def test_all_crops_of_a_frame_go_in_one_call_and_outputs_redecode(planar_session):
    runner = CountingRunner(planar_session)
    pipeline = StarMapPipeline(runner, EXACT)
    image = np.zeros((100, 200, 3), np.uint8)
    origins = [(0, 0), (60, 10), (120, 30)]
    for origin in origins:
        paint_blobs(image, origin, CELLS)
    boxes = [exact_box(o) for o in origins] + [[0, 0, 1, 1]]
    frame = pipeline.process(image, boxes)
    assert runner.batches == [3] and [o.status for o in frame.objects][:3] == ["ok"] * 3
    assert pipeline.process(image, np.zeros((0, 4))).objects == [] and runner.batches == [3]
    prepared = pipeline.prepare_crops(image, boxes)
    outputs = planar_session.run(prepared.batch)
    strict = EXACT.with_changes(peak_threshold=10.0)
    again = pipeline.process_outputs(outputs, prepared.transforms, prepared.kept, prepared.kept_indices,
                                     strict)
    assert [o.num_keypoints for o in again] == [0, 0, 0]
    same = pipeline.process_outputs(outputs, prepared.transforms, prepared.kept, prepared.kept_indices)
    for a, b in zip(same, frame.objects):
        np.testing.assert_allclose(a.keypoints_xy, b.keypoints_xy)
        np.testing.assert_allclose(a.quaternion, b.quaternion)
    with pytest.raises(ValueError, match="N transforms"):
        pipeline.process_outputs(outputs[:2], prepared.transforms, prepared.kept)


def test_bad_inputs_are_named(planar_session):
    pipeline = StarMapPipeline(planar_session)
    with pytest.raises(ValueError, match="RGB uint8"):
        pipeline.process(np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match="RGB uint8"):
        pipeline.process(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        pipeline.process(np.zeros((10, 10, 3), np.uint8), [[1, 2, 3]])
    for bad in (dict(solver="ransac"), dict(min_keypoints=2), dict(crop_scale=0.0), dict(max_peaks=0),
                dict(keypoint_id_max_distance=-1.0), dict(peak_threshold=float("nan"))):
        with pytest.raises(ValueError, match="DecodeConfig"):
            DecodeConfig(**bad)


# --- results -> messages (result_messages) -------------------------------------------------------------


def _frame_with_estimate(planar_session):
    image = np.zeros((100, 140, 3), np.uint8)
    paint_blobs(image, (30, 20), CELLS)
    boxes = Boxes(np.array([exact_box((30, 20)), [0, 0, 1, 1]], float), np.ones(2), ("box", "x"))
    return image, StarMapPipeline(planar_session, EXACT).process(image, boxes)


def test_keypoint_table_and_pointcloud_round_trip(planar_session):
    from std_msgs.msg import Header

    from starmap_ros.ros.pointcloud import KEYPOINT_DTYPE, pointcloud2_to_structured
    from starmap_ros.ros.result_messages import keypoint_table, keypoints_message

    _, frame = _frame_with_estimate(planar_session)
    table = keypoint_table(frame)
    obj = frame.objects[0]
    assert table.dtype == KEYPOINT_DTYPE and len(table) == obj.num_keypoints
    assert (table["object_index"] == 0).all()
    np.testing.assert_allclose(table["u"], obj.keypoints_xy[:, 0], atol=1e-4)
    np.testing.assert_array_equal(table["keypoint_id"], obj.keypoint_ids)
    back = pointcloud2_to_structured(keypoints_message(frame, Header(frame_id="cam")))
    np.testing.assert_array_equal(np.array(back), table)
    nothing = StarMapPipeline(planar_session).process(np.zeros((8, 8, 3), np.uint8), np.zeros((0, 4)))
    empty = keypoint_table(nothing)
    assert empty.shape == (0,) and empty.dtype == KEYPOINT_DTYPE


def test_poses_follow_the_documented_conventions(planar_session):
    from std_msgs.msg import Header

    from starmap_ros.ros.result_messages import (
        PinholeCamera,
        object_position,
        pose_array_message,
        pose_stamped_messages,
    )

    _, frame = _frame_with_estimate(planar_session)
    header = Header(frame_id="camera_optical_frame")
    camera = PinholeCamera.assumed((100, 140))
    assert (camera.fx, camera.cx, camera.cy) == (140.0, 69.5, 49.5)
    poses = pose_array_message(frame, header, camera)
    assert len(poses.poses) == 2 and poses.header.frame_id == "camera_optical_frame"
    q0, q1 = (np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])
              for p in poses.poses)
    np.testing.assert_allclose(q0, frame.objects[0].quaternion)
    np.testing.assert_array_equal(q1, [0, 0, 0, 0])
    u, v = 30 + 31.5, 20 + 31.5  # the box centre
    position = poses.poses[0].position
    expected = [(u - 69.5) / 140, (v - 49.5) / 140, 1.0]
    np.testing.assert_allclose([position.x, position.y, position.z], expected)
    assert len(pose_stamped_messages(frame, header, camera)) == 1
    calibrated = PinholeCamera(200.0, 200.0, 69.5, 49.5, calibrated=True)
    obj = frame.objects[0]
    metric = object_position(obj, calibrated, object_size_m=0.5)
    np.testing.assert_allclose(metric[2], 200.0 * 0.5 / (obj.scale * obj.transform.side))
    assert object_position(obj, camera, object_size_m=0.5)[2] == 1.0  # uncalibrated: unit depth


def test_camera_info_needs_a_calibration():
    from sensor_msgs.msg import CameraInfo

    from starmap_ros.ros.result_messages import PinholeCamera

    camera = PinholeCamera.from_camera_info(CameraInfo(k=[500.0, 0, 320, 0, 510, 240, 0, 0, 1]))
    assert (camera.fx, camera.fy, camera.cx, camera.cy, camera.calibrated) == (500, 510, 320, 240, True)
    with pytest.raises(ValueError, match="use_camera_info"):
        PinholeCamera.from_camera_info(CameraInfo())


def test_markers_and_debug_image(planar_session):
    from std_msgs.msg import Header
    from visualization_msgs.msg import Marker

    from starmap_ros.ros.image_codec import image_to_array
    from starmap_ros.ros.result_messages import PinholeCamera, debug_image_message, marker_array_message

    image, frame = _frame_with_estimate(planar_session)
    header = Header(frame_id="cam")
    markers = marker_array_message(frame, header, PinholeCamera.assumed(image.shape)).markers
    assert markers[0].action == Marker.DELETEALL
    axes = [m for m in markers if m.ns == "starmap_axes"]
    dots = [m for m in markers if m.ns == "starmap_keypoints"]
    assert len(axes) == 1 and len(axes[0].points) == 6
    assert len(dots) == 1 and len(dots[0].points) == len(CELLS)
    debug = image_to_array(debug_image_message(image, frame, header))
    assert debug.shape == image.shape and (debug != image).any()
    assert (image[0, 0] == 0).all()  # the input is not drawn on
