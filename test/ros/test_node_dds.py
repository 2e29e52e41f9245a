"""A real three-process test over DDS on loopback: a publisher process sends 640x480 images and box tables,
the node process (``python -m starmap_ros.ros.node --ros-args --params-file ...``) answers, and this process
checks the outputs against StarMapPipeline on the same inputs, changes peak_threshold at run time through the
node's set_parameters service, reads /diagnostics and the declared parameters, and stops the node with SIGINT.

Run as ``python -m test.ros.test_node_dds publish`` it is the publisher process.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from starmap_ros.core.boxes import Boxes
from starmap_ros.ros.parameters import PARAMETER_NAMES
from starmap_ros.ros.pointcloud import BOX_TABLE_DTYPE, pointcloud2_to_structured
from starmap_ros.ros.result_messages import PinholeCamera, keypoint_table, object_position
from starmap_ros.runtime.model_spec import IMAGENET_STD
from starmap_ros.runtime.pipeline import DecodeConfig, StarMapPipeline
from starmap_ros.runtime.session import StarMapSession
from starmap_ros.tools.node_driver import NodeDriver
from starmap_ros.tools.node_process import LoggedProcess, NodeProcess, ros_process, stop_quietly
from test.runtime.tiny_model import build_tiny_model

REPO = Path(__file__).resolve().parents[2]
DOMAIN_ID = 47
S, G, CELL = 64, 16, 4
HEIGHT, WIDTH = 480, 640
# starmap = normalised red, canview = (normalised green, normalised blue in green's units, 0), depth 0.
WEIGHTS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, IMAGENET_STD[2] / IMAGENET_STD[1]], [0, 0, 0], [0, 0, 0]])
STRONG, WEAK = 255, 150  # red levels: starmap 2.25 and 0.45 (normalised)
LAYOUT = [(3, 2, STRONG), (12, 3, STRONG), (7, 8, STRONG), (4, 13, STRONG), (13, 12, STRONG),
          (9, 5, WEAK), (2, 9, WEAK)]
ORIGIN_A, ORIGIN_B = (100, 80), (400, 200)
EXACT = DecodeConfig(crop_scale=1.0)  # crops of the exact boxes are then pixel copies of the image


def _exact_box(origin):
    return [origin[0] - 0.5, origin[1] - 0.5, origin[0] + S - 0.5, origin[1] + S - 0.5]


def _paint(image: np.ndarray, origin, turned: bool) -> None:
    for col, row, red in LAYOUT:
        g, b = (220 - 12 * row, 220 - 12 * col) if turned else (40 + 12 * col, 220 - 12 * row)
        x0, y0 = origin[0] + col * CELL, origin[1] + row * CELL
        image[y0:y0 + CELL, x0:x0 + CELL] = (red, g, b)


def make_scene(copies: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The image (H, W, 3) RGB and its box table (BOX_TABLE_DTYPE). Default: object A (canview follows the
    layout: identity view), object B (canview turned 90 degrees about the view z), a too-small box, an empty
    box. With ``copies`` = N: N copies of object A on a grid (for latency runs)."""
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    if copies is None:
        _paint(image, ORIGIN_A, False)
        _paint(image, ORIGIN_B, True)
        boxes = [_exact_box(ORIGIN_A), _exact_box(ORIGIN_B), [10, 10, 12, 12], [300, 400, 360, 460]]
    else:
        origins = [(20 + 80 * (i % 7), 20 + 80 * (i // 7)) for i in range(copies)]
        for origin in origins:
            _paint(image, origin, False)
        boxes = [_exact_box(o) for o in origins]
    table = np.zeros(len(boxes), dtype=BOX_TABLE_DTYPE)
    for i, box in enumerate(boxes):
        table[i] = (*box, 0.9 - 0.01 * i, i)
    return image, table


def run_publisher(rate_hz: float, copies: int | None = None) -> None:
    """Publish the scene on ``image`` and ``detections`` (reliable) with fresh stamps until SIGINT/SIGTERM."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import PointCloud2

    from starmap_ros.ros.image_codec import array_to_image
    from starmap_ros.ros.pointcloud import structured_to_pointcloud2

    rclpy.init()
    node = rclpy.create_node("scene_publisher")
    image_pub = node.create_publisher(_image_type(), "image", 10)
    box_pub = node.create_publisher(PointCloud2, "detections", 10)
    image, table = make_scene(copies)

    def publish() -> None:
        msg = array_to_image(image, "rgb8")
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.header.frame_id = "camera_optical_frame"
        image_pub.publish(msg)
        box_pub.publish(structured_to_pointcloud2(table, msg.header))

    node.create_timer(1.0 / rate_hz, publish)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _image_type():
    from sensor_msgs.msg import Image

    return Image


# ---------------------------------------------------------------------------------------------------------


def _node(tmp_path: Path, ros_args: list[str], log: str = "node.log", params: Path | None = None) -> NodeProcess:
    return NodeProcess(params, DOMAIN_ID, tmp_path / log, ros_args, cwd=REPO).start()


def _publisher(tmp_path: Path, *args: str) -> LoggedProcess:
    return ros_process("test.ros.test_node_dds", DOMAIN_ID, tmp_path / "publisher.log", ["publish", *args],
                       cwd=REPO).start()


def _params_file(tmp_path: Path, model: Path) -> Path:
    config = yaml.safe_load((REPO / "config" / "starmap.yaml").read_text())
    key = next(iter(config))
    config[key]["ros__parameters"].update(model_path=str(model), class_names="box", threads=1, crop_scale=1.0)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


class Outputs:
    """The node's outputs as this test's NodeDriver receives them (keyed by header stamp, ns)."""

    def __init__(self, driver: NodeDriver):
        from geometry_msgs.msg import PoseArray, PoseStamped
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import Image, PointCloud2
        from visualization_msgs.msg import MarkerArray

        self.driver = driver
        self.keypoints = driver.subscribe(PointCloud2, "/starmap_node/keypoints")
        self.poses = driver.subscribe(PoseArray, "/starmap_node/poses")
        self.pose = driver.subscribe(PoseStamped, "/starmap_node/pose", QoSProfile(depth=50))
        self.markers = driver.subscribe(MarkerArray, "/starmap_node/markers")
        self.debug_images = driver.subscribe(Image, "/starmap_node/debug_image", QoSProfile(depth=2))

    def frame(self, stamp: int):
        """(keypoints PointCloud2, PoseArray, [PoseStamped]) of one stamp."""
        return (self.keypoints.by_stamp()[stamp][-1], self.poses.by_stamp()[stamp][-1],
                self.pose.by_stamp().get(stamp, []))

    def complete_frame(self, after_ns: int = 0):
        """The newest stamp > after_ns with keypoints, poses and as many PoseStamped as estimates."""
        keypoints, poses, pose = self.keypoints.by_stamp(), self.poses.by_stamp(), self.pose.by_stamp()
        for stamp in sorted(keypoints, reverse=True):
            if stamp <= after_ns or stamp not in poses:
                continue
            estimates = sum(1 for p in poses[stamp][-1].poses if p.orientation.w or p.orientation.x
                            or p.orientation.y or p.orientation.z)
            if len(pose.get(stamp, [])) == estimates:
                return stamp
        return None

    def wait_frame(self, after_ns: int, timeout: float, what: str) -> int:
        return self.driver.wait_until(lambda: self.complete_frame(after_ns), timeout, what)


def send_bad_image_until_counted(driver: NodeDriver, timeout: float = 20.0) -> int:
    """Publish a YUV422 image with a matching box table until /diagnostics counts a bad image; also subscribe
    to ~/poses asking for transient-local durability, which the node's volatile publisher cannot offer.
    Returns the stamp (ns) of the last bad image."""
    from geometry_msgs.msg import PoseArray
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from sensor_msgs.msg import Image

    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    driver.subscribe(PoseArray, "/starmap_node/poses", latched)
    _, table = make_scene()
    since, deadline = time.monotonic(), time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = Image(height=2, width=2, encoding="yuv422", step=4, data=bytes(8))
        msg.header.frame_id = driver.frame_id
        sent = driver.publish(msg, driver.detections_message(table, 0), stamp_ns=time.time_ns())
        time.sleep(0.3)
        counted = [d for d in driver.diagnostics_since(since) if d.count("dropped_bad_image")]
        if counted:
            assert "yuv422" in counted[0].values["last_error"], counted[0].values["last_error"]
            return sent
    raise AssertionError("the node's diagnostics never counted the bad image")


def _check_frame(outputs: Outputs, stamp: int, pipeline: StarMapPipeline, config: DecodeConfig):
    """Compare the node's messages for ``stamp`` with the pipeline's result on the scene; returns it."""
    image, table = make_scene()
    boxes = Boxes(np.stack([table[k] for k in ("x_min", "y_min", "x_max", "y_max")], axis=1), table["score"],
                  tuple(str(c) for c in table["class_id"]))
    frame = pipeline.process(image, boxes, config)
    expected = keypoint_table(frame)
    keypoints, pose_array, stamped = outputs.frame(stamp)
    got = np.array(pointcloud2_to_structured(keypoints))
    assert got.dtype.names == expected.dtype.names and got.shape == expected.shape
    for name in expected.dtype.names:
        np.testing.assert_allclose(got[name], expected[name], atol=1e-5, err_msg=name)
    camera = PinholeCamera.assumed(image.shape)
    poses = pose_array.poses
    assert len(poses) == len(frame.objects) == 4
    for pose, obj in zip(poses, frame.objects):
        q = [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
        np.testing.assert_allclose(q, obj.quaternion if obj.has_estimate else [0, 0, 0, 0], atol=1e-6)
        np.testing.assert_allclose([pose.position.x, pose.position.y, pose.position.z],
                                   object_position(obj, camera), atol=1e-9)
    assert len(stamped) == frame.num_estimates
    for msg, obj in zip(stamped, [o for o in frame.objects if o.has_estimate]):
        assert msg.header.frame_id == "camera_optical_frame"
        np.testing.assert_allclose([msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z,
                                    msg.pose.orientation.w], obj.quaternion, atol=1e-6)
    return frame


@pytest.mark.slow
def test_node_over_dds(tmp_path):
    model = build_tiny_model(tmp_path / "tiny.onnx", S, G, weights=WEIGHTS)
    node = _node(tmp_path, ["-p", "detections_type:=box_table"], params=_params_file(tmp_path, model))
    publisher = _publisher(tmp_path, "--rate", "5")
    driver = None
    try:
        driver = NodeDriver(DOMAIN_ID)
        outputs = Outputs(driver)
        pipeline = StarMapPipeline(StarMapSession(model, threads=1), class_names={"0": "box"})
        stamp = outputs.wait_frame(0, 60.0, "a first complete output frame")
        frame = _check_frame(outputs, stamp, pipeline, EXACT)
        statuses = [o.status for o in frame.objects]
        assert statuses == ["ok", "ok", "rejected_box:too_small", "too_few_keypoints"]
        assert frame.objects[0].num_keypoints == 7 and (frame.objects[0].keypoint_ids >= 0).all()
        assert (frame.objects[1].keypoint_ids == -1).all()  # class id 1 has no category name: no template
        turned = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        np.testing.assert_allclose(frame.objects[1].rotation_view, turned, atol=1e-5)
        optical = np.diag([1.0, -1.0, -1.0])  # identity view rotation in the optical frame (REP 103)
        np.testing.assert_allclose(frame.objects[0].rotation_optical, optical, atol=1e-5)

        # ~/markers and ~/debug_image are built because this process subscribes to them
        driver.wait_until(lambda: len(outputs.markers) and len(outputs.debug_images), 20.0,
                          "markers and a debug image")
        namespaces = [m.ns for m in outputs.markers.messages()[-1].markers]
        assert namespaces.count("starmap_axes") == 2 and namespaces.count("starmap_keypoints") == 2
        debug = outputs.debug_images.messages()[-1]
        assert (debug.width, debug.height, debug.encoding) == (WIDTH, HEIGHT, "rgb8")

        rejected = driver.set_parameters(peak_threshold=5.0)[0]
        assert not rejected.successful
        rejected = driver.set_parameters(solver="ransac")[0]
        assert not rejected.successful and "solver" in rejected.reason
        assert not driver.set_parameters(model_path="/elsewhere.onnx")[0].successful  # read-only
        assert driver.set_parameters(peak_threshold=0.6)[0].successful
        changed_at = time.time_ns()
        stamp = outputs.wait_frame(changed_at, 30.0, "a frame after the change")
        frame = _check_frame(outputs, stamp, pipeline, EXACT.with_changes(peak_threshold=0.6))
        assert frame.objects[0].num_keypoints == 5  # the two weak peaks (0.45) are gone

        def steady():  # a full period while the publisher sends 5 frames/s (the first one includes start-up)
            return [d for d in driver.diagnostics_since(0.0) if float(d.values.get("rate_frames_hz", "0")) >= 3.0]

        diagnostics = driver.wait_until(steady, 20.0, "diagnostics of a period with >= 3 frames/s")
        values = diagnostics[-1].values
        assert "starmap_node" in diagnostics[-1].name
        assert float(values["rate_images_hz"]) >= 3.0 and float(values["inference_ms_mean"]) > 0
        assert float(values["latency_ms_mean"]) > 0 and float(values["objects_per_frame"]) == 4.0
        assert values["dropped_box_too_small"] != "0"

        bad_at = send_bad_image_until_counted(driver)
        stamp = outputs.wait_frame(bad_at, 30.0, "frames after a bad image")
        _check_frame(outputs, stamp, pipeline, EXACT.with_changes(peak_threshold=0.6))  # the node lives on

        names = driver.list_parameters()
        builtin = {"use_sim_time", "start_type_description_service"}  # every rclpy node declares these
        ours = {n for n in names if not n.startswith("qos_overrides.") and n not in builtin}
        assert ours == set(PARAMETER_NAMES)
        assert "qos_overrides./image.subscription.reliability" in names
    finally:
        if driver is not None:
            driver.close()
        stop_quietly(publisher)
        status = stop_quietly(node)
    log = node.log_text()
    assert "starmap_node ready" in log and "XMLPARSER" not in log, log
    assert "image rejected: unsupported image encoding 'yuv422'" in log, log
    assert "incompatible QoS peer(s) (policy DURABILITY)" in log, log
    assert status == 0, f"node exit status {status}\n{log}"


def _vision_msgs_installed() -> bool:
    try:
        import vision_msgs.msg  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.slow
def test_node_refuses_to_start_with_a_clear_message(tmp_path):
    model = build_tiny_model(tmp_path / "t.onnx", S, G)
    cases = {  # log name: (extra ROS arguments, texts the error must contain)
        "missing": (["detections_type:=none", f"model_path:={tmp_path / 'absent.onnx'}"],
                    ["model_path", "absent.onnx"]),
        "vision": (["detections_type:=vision_msgs", f"model_path:={model}"],
                   ["vision_msgs package is not installed", "'box_table'", "'none'"]),
        "range": (["detections_type:=none", f"model_path:={model}", "peak_threshold:=3.0"],
                  ["peak_threshold", "out of range"]),
        "type": (["detections_type:=none", f"model_path:={model}", "crop_scale:=2"],
                 ["crop_scale", "decimal point"]),
    }
    if _vision_msgs_installed():
        del cases["vision"]  # that refusal cannot happen where vision_msgs exists
    processes = {}
    for name, (arguments, _) in cases.items():
        ros_args = [a for argument in arguments for a in ("-p", argument)]
        processes[name] = _node(tmp_path, ros_args, f"{name}.log")
    for name, (_, texts) in cases.items():
        assert processes[name].wait_exit(timeout=60) == 1, name
        log = processes[name].log_text()
        assert "starmap_node cannot start" in log and all(t in log for t in texts), log
        assert "Traceback" not in log, log


@pytest.mark.long
@pytest.mark.parametrize("objects", [1, 8])
def test_node_latency(tmp_path, objects):
    """End-to-end latency (image stamp -> outputs published, from /diagnostics) with N objects, tiny model.
    Prints the figures; run with ``pytest -m long -s -k latency``."""
    model = build_tiny_model(tmp_path / "tiny.onnx", S, G, weights=WEIGHTS)
    node = _node(tmp_path, ["-p", "detections_type:=box_table", "-p", "threads:=2"],
                 params=_params_file(tmp_path, model))
    publisher = _publisher(tmp_path, "--rate", "10", "--objects", str(objects))
    driver = None
    try:
        driver = NodeDriver(DOMAIN_ID)
        outputs = Outputs(driver)
        outputs.wait_frame(0, 60.0, "a first output frame")
        since = time.monotonic()
        driver.wait_until(lambda: len(driver.diagnostics_since(since)) >= 6, 30.0, "six diagnostics periods")
        periods = [{k: float(v) for k, v in d.values.items() if k.endswith(("_ms_mean", "_hz"))}
                   for d in driver.diagnostics_since(since)[1:]]
        latency = np.median([p["latency_ms_mean"] for p in periods])
        inference = np.median([p["inference_ms_mean"] for p in periods])
        frames = np.median([p["rate_frames_hz"] for p in periods])
        print(f"\n{objects} object(s), 640x480 rgb8 at 10 Hz: latency {latency:.1f} ms (stamp -> published), "
              f"model {inference:.2f} ms, {frames:.1f} frames/s")
        assert 0 < latency < 1000 and frames > 5
    finally:
        if driver is not None:
            driver.close()
        stop_quietly(publisher)
        stop_quietly(node)


# --- diagnostics figures (no DDS) ------------------------------------------------------------------------


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_node_stats_rates_drops_and_levels():
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticStatus

    from starmap_ros.ros.diagnostics import NodeStats, diagnostic_array, level_and_message

    clock = FakeClock()
    stats = NodeStats(clock)
    for _ in range(10):
        stats.received("images")
    stats.frame(objects=3, estimates=2, inference_ms=12.0, latency_ms=40.0)
    stats.frame(objects=1, estimates=0, inference_ms=8.0, latency_ms=20.0)
    clock.now += 2.0
    snap = stats.snapshot()
    assert snap["rates_hz"]["images"] == 5.0 and snap["rates_hz"]["frames"] == 1.0
    assert snap["objects_per_frame"] == 2.0 and snap["estimates_per_frame"] == 1.0
    assert snap["latency_ms_mean"] == 30.0 and snap["inference_ms_max"] == 12.0
    assert level_and_message(snap)[0] == "OK"
    stats.received("images")
    stats.dropped("frame_replaced", 2)
    clock.now += 1.0
    snap = stats.snapshot()
    assert level_and_message(snap)[0] == "WARN" and snap["drops"] == {"frame_replaced": 2}
    stats.error("image rejected: bad encoding")
    stats.dropped("bad_image")
    clock.now += 1.0
    array = diagnostic_array(stats.snapshot(), Time(sec=5), "starmap_node: StarMap pipeline", "/starmap_node")
    status = array.status[0]
    assert status.level == DiagnosticStatus.ERROR and isinstance(status.level, bytes)
    values = {kv.key: kv.value for kv in status.values}
    assert values["dropped_frame_replaced"] == "2" and values["dropped_bad_image"] == "1"
    assert values["last_error"] == "image rejected: bad encoding" and values["frames_total"] == "2"
    assert "not visible" in values["transport_losses"]
    clock.now += 1.0
    assert level_and_message(stats.snapshot())[0] == "OK"  # nothing happened in the last period


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Publisher process of test_node_dds.")
    parser.add_argument("role", choices=["publish"], help="what to run")
    parser.add_argument("--rate", type=float, default=5.0, help="frames per second")
    parser.add_argument("--objects", type=int, default=None, help="N copies of one object instead of the "
                        "default four-box scene (latency runs)")
    args = parser.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    run_publisher(args.rate, args.objects)


if __name__ == "__main__":
    main()
