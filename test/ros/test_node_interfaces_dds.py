"""The node's ROS interfaces over DDS (issues 14 and 16): vision_msgs in and ~/detections out, keypoints with
x, y, z, compressed images, camera_info perspective crops, bad CameraInfo and bad compressed images, and the
lifecycle node. Run under the DDS lock (flock /tmp/starmap_dds.lock ...).

Two processes where the node's own start-up matters (the vision_msgs and compressed node processes); the
perspective and lifecycle tests run the real node classes in this process, spun by an executor thread, with
a ground-truth runner injected (``StarMapNode(runner=...)``: an exact ONNX model of the dot oracle is not
practical), and still talk to them only through DDS messages and services from a ``NodeDriver``.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from test.ros.vision_msgs_defs import rclpy_vision_msgs  # noqa: E402

# make test builds vision_msgs and tf2_msgs (make vision-msgs): there a missing build fails instead of skipping
pytestmark = pytest.mark.usefixtures("_interfaces_built")


@pytest.fixture(scope="module")
def _interfaces_built():
    rclpy_vision_msgs()
    pytest.importorskip("tf2_msgs.msg", reason="tf2_msgs is built by `make vision-msgs`")

from starmap_ros.core.geometry import matrix_from_quaternion, rotation_error  # noqa: E402
from starmap_ros.ros.dds_env import dds_environment  # noqa: E402
from starmap_ros.runtime.pipeline import StarMapPipeline  # noqa: E402
from starmap_ros.tools.node_driver import NodeDriver, blob_image, box_table, set_stamp  # noqa: E402
from starmap_ros.tools.node_process import NodeProcess, stop_quietly, write_params_file  # noqa: E402
from starmap_ros.tools.tiny_model import write_tiny_model  # noqa: E402
from test.ros.spun_node import SpunNode  # noqa: E402

DOMAIN_ID = 57  # unique among the tests (grep DOMAIN_ID)
REPO = Path(__file__).resolve().parents[2]
BOXES = np.array([[20.0, 20.0, 84.0, 84.0], [120.0, 30.0, 180.0, 90.0]])
IDS = ["zeta-7", "alpha-2"]  # not sorted: the output must keep the input's order
HEIGHT, WIDTH = 120, 200


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return write_tiny_model(tmp_path_factory.mktemp("interfaces") / "tiny.onnx")


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A bag-test model and frame whose objects have 5 to 7 keypoints each (well-conditioned poses, so JPEG
    noise moves them by a degree or so): (model, RGB image, boxes)."""
    from test.bag.bag_factory import make_scenes, tiny_model

    frame = make_scenes(5, seed=7)[0]
    return tiny_model(tmp_path_factory.mktemp("scene")), frame.image, frame.boxes


@pytest.fixture
def dds_env(monkeypatch):
    """This process on the test's domain with the Fast DDS profile (in-process nodes and drivers)."""
    for key, value in dds_environment(DOMAIN_ID).items():
        if key.startswith(("ROS_", "FAST")):
            monkeypatch.setenv(key, value)


def detection2d_array(boxes, ids, stamp_ns: int, frame_id: str = "camera_optical_frame"):
    from vision_msgs.msg import (
        BoundingBox2D,
        Detection2D,
        Detection2DArray,
        ObjectHypothesis,
        ObjectHypothesisWithPose,
        Point2D,
        Pose2D,
    )

    detections = []
    for (x0, y0, x1, y1), detection_id in zip(boxes, ids):
        bbox = BoundingBox2D(center=Pose2D(position=Point2D(x=(x0 + x1) / 2, y=(y0 + y1) / 2)),
                             size_x=float(x1 - x0), size_y=float(y1 - y0))
        hypothesis = ObjectHypothesisWithPose(hypothesis=ObjectHypothesis(class_id="box", score=0.9))
        detections.append(Detection2D(results=[hypothesis], bbox=bbox, id=detection_id))
    msg = Detection2DArray(detections=detections)
    msg.header.frame_id = frame_id
    set_stamp(msg.header, stamp_ns)
    for detection in msg.detections:
        detection.header = msg.header
    return msg


def jpeg_message(image: np.ndarray, stamp_ns: int, data: bytes | None = None, fmt="rgb8; jpeg compressed bgr8"):
    """A CompressedImage as image_transport writes it (quality 100, no chroma subsampling), or with ``data``."""
    from sensor_msgs.msg import CompressedImage

    if data is None:
        ok, encoded = cv2.imencode(".jpg", image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 100,
                                                               cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                                                               cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
        data = encoded.tobytes()
    msg = CompressedImage(format=fmt)
    msg.data = bytes(data)
    msg.header.frame_id = "camera_optical_frame"
    set_stamp(msg.header, stamp_ns)
    return msg


def huge_png_header() -> bytes:
    """A PNG whose IHDR claims 100000 x 100000 pixels (and nothing else worth decoding)."""
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", 100000, 100000, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    return b"\x89PNG\r\n\x1a\n" + chunk


def quaternions(poses_msg) -> list:
    return [(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) for p in poses_msg.poses]


def angle_deg(q1, q2) -> float:
    return float(np.rad2deg(rotation_error(matrix_from_quaternion(q1), matrix_from_quaternion(q2))))


def wait_for(inbox, stamp_ns: int, driver, timeout: float = 10.0):
    return driver.wait_until(lambda: inbox.by_stamp().get(stamp_ns), timeout, f"an answer stamped {stamp_ns}")[0]


def until_answered(driver, inbox, publish, attempts: int = 4, wait_s: float = 6.0):
    """publish(stamp) until ``inbox`` holds a message with that stamp (best effort may lose one)."""
    for _ in range(attempts):
        stamp = time.time_ns()
        publish(stamp)
        try:
            return stamp, wait_for(inbox, stamp, driver, wait_s)
        except TimeoutError:
            continue
    raise AssertionError(f"no answer after {attempts} tries")


# --- two processes: vision_msgs in, ~/detections out, raw and compressed nodes ---------------------------------
def test_vision_msgs_detections_keypoints_and_compressed_input_over_dds(tmp_path, scene):
    from geometry_msgs.msg import PoseArray
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import CompressedImage, PointCloud2
    from tf2_msgs.msg import TFMessage
    from vision_msgs.msg import Detection2DArray, Detection3DArray

    from starmap_ros.ros.pointcloud import pointcloud2_to_structured

    model, image, boxes = scene
    common = {"model_path": str(model), "detections_type": "vision_msgs", "threads": 1, "sync_slop": 0.0,
              "diagnostics_period": 0.5}
    raw_params = write_params_file(tmp_path / "raw.yaml", {**common, "publish_tf": True, "tf_prefix": "obj_"})
    raw_node = NodeProcess(raw_params, DOMAIN_ID, tmp_path / "raw.log", cwd=REPO).start()
    jpeg_params = write_params_file(tmp_path / "jpeg.yaml", {**common, "image_transport": "compressed"},
                                    node_name="starmap_jpeg")
    jpeg_node = NodeProcess(jpeg_params, DOMAIN_ID, tmp_path / "jpeg.log", ["-r", "__node:=starmap_jpeg"],
                            cwd=REPO).start()
    driver = None
    try:
        raw_node.wait_ready()
        jpeg_node.wait_ready()
        driver = NodeDriver(DOMAIN_ID, node_name="starmap_jpeg", detections_topic="/unused_box_table")
        detections_pub = driver.node.create_publisher(Detection2DArray, "/detections", QoSProfile(depth=5))
        compressed_pub = driver.node.create_publisher(CompressedImage, "/image/compressed", QoSProfile(depth=5))
        out3d = driver.subscribe(Detection3DArray, "/starmap_node/detections")
        keypoints = driver.subscribe(PointCloud2, "/starmap_node/keypoints")
        raw_poses = driver.subscribe(PoseArray, "/starmap_node/poses")
        tf = driver.subscribe(TFMessage, "/tf")
        jpeg_poses = driver.subscribe(PoseArray, "/starmap_jpeg/poses")
        driver.wait_until(lambda: detections_pub.get_subscription_count() >= 2 and compressed_pub.
                          get_subscription_count() and driver.image_pub.get_subscription_count(), 30.0,
                          "both nodes' subscriptions")
        def publish(stamp):
            detections_pub.publish(detection2d_array(boxes, IDS, stamp))
            driver.image_pub.publish(driver.image_message(image, stamp))
            compressed_pub.publish(jpeg_message(image, stamp))

        stamp, array = until_answered(driver, out3d, publish)
        assert [d.id for d in array.detections] == IDS
        assert [d.results[0].hypothesis.class_id for d in array.detections] == ["box", "box"]
        assert array.header.frame_id == "camera_optical_frame"
        cloud = pointcloud2_to_structured(wait_for(keypoints, stamp, driver))
        assert {"x", "y", "z", "u", "v", "object_index"} <= set(cloud.dtype.names) and len(cloud) > 0
        np.testing.assert_allclose(cloud["z"], 1.0)  # unit depth without camera_info and object_sizes
        assert np.all(np.isfinite(cloud["x"])) and np.all(np.isfinite(cloud["y"]))
        raw, jpeg = quaternions(wait_for(raw_poses, stamp, driver)), quaternions(wait_for(jpeg_poses, stamp, driver))
        _check_tf(driver, tf, stamp, raw)
        assert len(raw) == len(jpeg) == 2
        for q_raw, q_jpeg in zip(raw, jpeg):
            assert (np.linalg.norm(q_raw) > 0) == (np.linalg.norm(q_jpeg) > 0)
            if np.linalg.norm(q_raw) > 0:
                assert angle_deg(q_raw, q_jpeg) < 3.0  # JPEG noise only
        _bad_compressed_images_are_counted(driver, compressed_pub, image, publish,
                                           lambda s: detections_pub.publish(detection2d_array(boxes, IDS, s)))
    finally:
        if driver is not None:
            driver.close()
        codes = stop_quietly(raw_node), stop_quietly(jpeg_node)
    assert codes == (0, 0), raw_node.log_text() + jpeg_node.log_text()


def _check_tf(driver, inbox, stamp, quaternions_xyzw) -> None:
    """publish_tf: one child frame per object with an estimate, named obj_<class>_<detection id>, parent the
    image's frame, rotation = the published pose's."""
    message = driver.wait_until(lambda: [m for m in inbox.messages() if any(
        t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec == stamp for t in m.transforms)], 10.0,
        "a /tf message of the frame")[0]
    by_child = {t.child_frame_id: t for t in message.transforms}
    expected = {f"obj_box_{i.replace('-', '_')}": q for i, q in zip(IDS, quaternions_xyzw) if np.linalg.norm(q) > 0}
    assert set(by_child) == set(expected) and expected, (set(by_child), set(expected))
    for child, q in expected.items():
        transform = by_child[child]
        assert transform.header.frame_id == "camera_optical_frame"
        r = transform.transform.rotation
        assert angle_deg((r.x, r.y, r.z, r.w), q) < 1e-6


def _bad_compressed_images_are_counted(driver, compressed_pub, image, publish_good, publish_detections) -> None:
    """Corrupt, truncated, huge-header and unknown-format CompressedImages (each with its detections, since an
    image is decoded once paired): each a counted bad_image with the codec's named reason, and the node still
    answers a good frame afterwards."""
    good = bytes(jpeg_message(image, 1).data)
    cases = [("corrupt", good[:200] + bytes(len(good) - 200)), ("truncated", good[: len(good) // 2]),
             ("too_large", huge_png_header()), ("format", good)]
    for what, data in cases:
        before = driver.wait_diagnostics(lambda d: True, 10.0, "diagnostics").count("dropped_bad_image")
        fmt = "bmp" if what == "format" else "rgb8; jpeg compressed bgr8"
        for _ in range(4):
            stamp = time.time_ns()
            publish_detections(stamp)
            compressed_pub.publish(jpeg_message(image, stamp, data, fmt))
            try:
                status = driver.wait_diagnostics(lambda d, b=before: d.count("dropped_bad_image") > b, 3.0,
                                                 f"bad_image for the {what} image")
                break
            except TimeoutError:
                continue
        else:
            raise AssertionError(f"the {what} compressed image was never counted")
        assert "image rejected" in status.values["last_error"], status.values["last_error"]
    # alive: a good frame is still answered on ~/poses (NodeDriver's answers are the jpeg node's poses)
    for _ in range(4):
        stamp = time.time_ns()
        publish_good(stamp)
        try:
            driver.wait_until(lambda s=stamp: driver.answered(s), 6.0, "an answer after the bad images")
            return
        except TimeoutError:
            continue
    raise AssertionError("the compressed node stopped answering after the bad images")


# --- in-process nodes (injected runner / lifecycle), DDS messages only ------------------------------------------
class FocalOracle:
    """The dot oracle as the node's runner; ``crop_focals`` are set per frame by the test (the oracle needs
    each crop's focal length, which a real network has learned instead)."""

    def __init__(self):
        from test.runtime.dot_oracle import DotOracle

        self.oracle = DotOracle()
        self.spec = self.oracle.spec

    def run(self, batch):
        return self.oracle.run(batch)


def camera_info_message(k, width, height, model="plumb_bob"):
    from sensor_msgs.msg import CameraInfo

    d = [0.0] * 5 if model == "plumb_bob" else [0.0] * 4
    return CameraInfo(k=[float(v) for v in np.asarray(k).reshape(-1)], width=width, height=height,
                      distortion_model=model, d=d)


def test_camera_info_perspective_crops_and_bad_camera_info_over_dds(dds_env):
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import CameraInfo
    from vision_msgs.msg import Detection3DArray

    from starmap_ros.ros.node import StarMapNode
    from test.runtime.test_pipeline_perspective import HEIGHT as H
    from test.runtime.test_pipeline_perspective import WIDE, off_axis_scene
    from test.runtime.test_pipeline_perspective import WIDTH as W

    image, boxes, truths = off_axis_scene()  # 0, 15, 30 and 40 degrees off axis, 100-degree camera
    runner = FocalOracle()
    spun = SpunNode(StarMapNode, {"model_path": "unused", "detections_type": "box_table", "use_camera_info": True,
                                  "sync_slop": 0.0, "diagnostics_period": 0.5, "threads": 1}, DOMAIN_ID, runner)
    driver = NodeDriver(DOMAIN_ID)
    try:
        info_pub = driver.node.create_publisher(CameraInfo, "/camera_info", QoSProfile(depth=5))
        out3d = driver.subscribe(Detection3DArray, "/starmap_node/detections")
        driver.wait_for_node(30.0)
        driver.wait_until(lambda: info_pub.get_subscription_count(), 30.0, "the camera_info subscription")
        table = box_table(boxes)
        pipeline = StarMapPipeline(runner)

        def frame_errors(info, intrinsics):
            seen = driver.wait_diagnostics(lambda d: True, 10.0, "diagnostics").count("received_camera_info_total")
            for _ in range(5):
                info_pub.publish(info)
                try:
                    driver.wait_diagnostics(lambda d, s=seen: d.count("received_camera_info_total") > s, 3.0,
                                            "the camera_info arriving")
                    break
                except TimeoutError:
                    continue
            transforms = pipeline.prepare_crops(image, boxes, intrinsics=intrinsics).transforms
            runner.oracle.crop_focals = [WIDE.fx * runner.spec.input_size / t.side for t in transforms]
            _, array = until_answered(driver, out3d, lambda s: driver.send(image, table, s))
            rotations = [d.results[0].pose.pose.orientation for d in array.detections]
            return np.array([angle_deg((q.x, q.y, q.z, q.w), _quaternion(t)) for q, t in zip(rotations, truths)])

        good = camera_info_message(WIDE.matrix(), W, H)
        errors = frame_errors(good, WIDE)
        assert errors.max() < 1.0, errors  # independent of the off-axis angle: all within 1 degree
        bad_cases = [("bad_focal_length", camera_info_message(np.zeros((3, 3)), W, H)),
                     ("non_finite", camera_info_message(np.where(WIDE.matrix() > 400, np.nan, WIDE.matrix()), W, H)),
                     ("unknown_distortion_model", camera_info_message(WIDE.matrix(), W, H, "equidistant")),
                     ("size_mismatch", camera_info_message(WIDE.matrix(), 640, 480))]
        for reason, info in bad_cases:
            key = f"dropped_camera_info_fallback_{reason}"
            affine = frame_errors(info, None)  # still answered: the affine crop
            status = driver.wait_diagnostics(lambda d, k=key: d.count(k) >= 1, 10.0, key)
            assert "camera_info rejected" in status.values["last_error"], status.values["last_error"]
            assert affine.max() > 10.0, affine  # the affine crop's off-axis error is back
        assert frame_errors(good, WIDE).max() < 1.0  # and a good CameraInfo again restores the perspective crop
    finally:
        driver.close()
        spun.close()


def _quaternion(rotation):
    from starmap_ros.core.geometry import quaternion_from_matrix

    return quaternion_from_matrix(rotation)


def test_lifecycle_node_outputs_only_while_active(dds_env, model):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    from starmap_ros.ros.lifecycle_node import StarMapLifecycleNode

    spun = SpunNode(StarMapLifecycleNode, {"model_path": str(model), "detections_type": "box_table",
                                           "class_names": "box", "sync_slop": 0.0, "threads": 1}, DOMAIN_ID)
    driver = NodeDriver(DOMAIN_ID)
    image, table = blob_image(HEIGHT, WIDTH, BOXES), box_table(BOXES)
    try:
        def change(transition_id: int) -> str:
            request = ChangeState.Request(transition=Transition(id=transition_id))
            assert driver._call(ChangeState, "change_state", request, 10.0).success
            return driver._call(GetState, "get_state", GetState.Request(), 10.0).current_state.label

        def answered(attempts: int) -> bool:
            for _ in range(attempts):
                stamp = driver.send(image, table)
                try:
                    driver.wait_until(lambda s=stamp: driver.answered(s), 2.0, "an answer")
                    return True
                except TimeoutError:
                    continue
            return False

        assert driver._call(GetState, "get_state", GetState.Request(), 10.0).current_state.label == "unconfigured"
        assert change(Transition.TRANSITION_CONFIGURE) == "inactive"
        assert driver.image_pub.get_subscription_count() == 0  # configured, not subscribed yet
        assert not answered(2)
        assert change(Transition.TRANSITION_ACTIVATE) == "active"
        driver.wait_for_node(10.0)
        assert answered(5)
        assert change(Transition.TRANSITION_DEACTIVATE) == "inactive"
        driver.wait_until(lambda: driver.image_pub.get_subscription_count() == 0, 10.0, "unsubscribing")
        assert not answered(2)
        assert change(Transition.TRANSITION_CLEANUP) == "unconfigured"
        assert spun.node._session is None  # the model is unloaded
    finally:
        driver.close()
        spun.close()
