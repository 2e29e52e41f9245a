"""Two processes over DDS: `starmap-bag play` -> the live node -> its outputs equal the offline `run`, message
for message (box-table detections: vision_msgs is not importable in rclpy here). Every played image must reach
the node; on a loaded machine the node may replace a frame it had not started on (a counted drop), so the live
frames are compared with the offline frames of the same stamps."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rclpy.serialization import deserialize_message

from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.run import RunOptions, run_bag
from starmap_ros.ros.dds_env import dds_environment
from starmap_ros.ros.diagnostics import IMAGE_DROP_REASONS
from starmap_ros.tools.node_driver import NodeDriver, stamp_of
from starmap_ros.tools.node_process import NodeProcess, stop_quietly
from test.bag.bag_factory import DETECTIONS_TOPIC, IMAGE_TOPIC, make_scenes, tiny_model, write_bag

DOMAIN_ID = 61
REPO = Path(__file__).resolve().parents[2]
OUTPUTS = ("/starmap_node/poses", "/starmap_node/keypoints", "/starmap_node/pose")


def _params(path: Path, model: Path) -> Path:
    path.write_text(f"""starmap_node:
  ros__parameters:
    model_path: "{model}"
    threads: 1
    detections_type: "box_table"
    class_names: "box"
""")
    return path


def _offline(out: Path) -> dict[str, list[bytes]]:
    with BagReader(out / "bag") as reader:
        raw = {t: [] for t in OUTPUTS}
        for topic, _, _, data in reader.raw_messages(list(OUTPUTS)):
            raw[topic].append(bytes(data))
    return raw


def _classes():
    from geometry_msgs.msg import PoseArray, PoseStamped
    from sensor_msgs.msg import PointCloud2

    return PoseArray, PointCloud2, PoseStamped


@pytest.mark.slow
def test_play_to_live_node_equals_offline_run(tmp_path, monkeypatch):
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    model = tiny_model(tmp_path)
    scenes = make_scenes(6, seed=21)
    bag = write_bag(tmp_path / "bag", scenes, detections="box_table")
    params = _params(tmp_path / "params.yaml", model)
    run_bag(bag, tmp_path / "offline", params, RunOptions(progress=False))
    offline = _offline(tmp_path / "offline")
    assert len(offline["/starmap_node/poses"]) == len(scenes)

    env = dds_environment(DOMAIN_ID)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE",
                "FASTDDS_DEFAULT_PROFILES_FILE"):
        monkeypatch.setenv(key, env[key])  # this process's participant uses the profile too
    driver = NodeDriver(DOMAIN_ID, image_topic=IMAGE_TOPIC, detections_topic=DETECTIONS_TOPIC)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    received = {topic: driver.subscribe(cls, topic, qos, raw=True) for topic, cls in zip(OUTPUTS, _classes())}
    remaps = ["-r", f"image:={IMAGE_TOPIC}", "-r", f"detections:={DETECTIONS_TOPIC}"]
    node = NodeProcess(params, DOMAIN_ID, tmp_path / "node.log", remaps, cwd=REPO).start()
    try:
        # the subscriptions must be matched with the node's publishers before the first frame
        driver.wait_until(lambda: driver.node.count_publishers(OUTPUTS[0]) > 0, 60, "the node's ~/poses")
        time.sleep(1.0)
        play = subprocess.run([sys.executable, "-m", "starmap_ros.bag", "play", str(bag), "--rate", "0.5",
                               "--topic", IMAGE_TOPIC, "--topic", DETECTIONS_TOPIC, "--wait-for", IMAGE_TOPIC,
                               "--wait-for", DETECTIONS_TOPIC, "--wait-timeout", "30"],
                              env=env, cwd=REPO, capture_output=True, text=True, timeout=120)
        assert play.returncode == 0, play.stdout + play.stderr
        assert f"published {2 * len(scenes)} messages" in play.stdout
        # every image reaches the node; each becomes a frame or a counted drop (a loaded CI machine may
        # replace a frame the model had not started on: counted as frame_replaced, by design)
        accounted = driver.wait_diagnostics(
            lambda d: d.count("received_images_total") == len(scenes) and d.count("pending_images") == 0
            and d.count("frames_total") + sum(d.count(f"dropped_{r}") for r in IMAGE_DROP_REASONS) == len(scenes),
            30, "all six images accounted for as frames or counted drops")
        frames = accounted.count("frames_total")
        try:
            driver.wait_until(lambda: all(len(received[t]) >= frames for t in OUTPUTS), 30, "every output")
        except TimeoutError:
            pass  # the comparison below says what is missing
    finally:
        driver.close()
        stop_quietly(node)
    log = node.log_text()
    assert frames >= len(scenes) // 2, f"only {frames} of {len(scenes)} frames published; node log:\n{log}"
    # compared as messages: rmw leaves CDR padding bytes undefined, so equal messages may differ in bytes
    live = {t: [deserialize_message(raw, cls) for raw in received[t].messages()] for t, cls in zip(OUTPUTS, _classes())}
    assert len(live[OUTPUTS[0]]) == frames, f"{len(live[OUTPUTS[0]])} PoseArrays for {frames} frames:\n{log}"
    published = {stamp_of(m) for m in live[OUTPUTS[0]]}
    for topic, cls in zip(OUTPUTS, _classes()):
        want = [m for m in (deserialize_message(raw, cls) for raw in offline[topic]) if stamp_of(m) in published]
        assert live[topic] == want, f"{topic} differs; node log:\n{log}"


def test_play_rejects_bad_timing_before_touching_dds(tmp_path):
    from starmap_ros.bag.play import PlayOptions, play_bag

    with pytest.raises(ValueError, match="--delay must be >= 0"):
        play_bag(tmp_path / "absent", PlayOptions(start_delay_s=-1.0))
    with pytest.raises(ValueError, match="--rate must be > 0"):
        play_bag(tmp_path / "absent", PlayOptions(rate=0.0))


def test_play_helpers():
    from starmap_ros.bag.play import message_class, parse_remap

    assert parse_remap(["/a:=/b", " /c := /d "]) == {"/a": "/b", "/c": "/d"}
    with pytest.raises(ValueError, match="expected /recorded:=/published"):
        parse_remap(["/a=/b"])
    assert message_class("sensor_msgs/msg/Image").__name__ == "Image"
    try:  # no wheel exists; ``make vision-msgs`` builds the packaged definitions into the venv
        import vision_msgs.msg  # noqa: F401
    except ImportError:
        assert message_class("vision_msgs/msg/Detection2DArray") is None
    else:
        assert message_class("vision_msgs/msg/Detection2DArray").__name__ == "Detection2DArray"


def test_bag_tools_import_without_torch():
    script = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'torch' or name.startswith('torch.'):\n"
        "            raise ImportError('torch blocked')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import starmap_ros.bag.cli, starmap_ros.bag.run, starmap_ros.bag.tune, starmap_ros.bag.evaluate\n"
        "import starmap_ros.bag.play, starmap_ros.bag.report, starmap_ros.bag.demo_report\n"
        "assert 'torch' not in sys.modules\n"
        "print('ok')\n")
    result = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr
