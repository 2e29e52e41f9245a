"""``starmap-bag run`` throughput against the model-bound throughput, and ``tune`` over 50 values against one
pass, on a bag this module writes (640x480 rgb8 images, vision_msgs detections, ground-truth poses and
keypoints).

- run: frames/s of ``run_bag``'s frame loop (read, crop, model, decode, serialise and write the output bag)
  against the model-bound rate frames / (sum of the model calls' time) of the same run (its summary);
- tune: wall time of ``tune_bag`` sweeping ``peak_threshold`` over 50 values (0.01 ... 0.50) against the wall
  time of one ``run_bag`` call over the same bag (both from the call to its return: opening the bag and
  loading the model included); the network pass and the sweep are reported apart, and a one-value tune
  beside them.
Each is repeated and the repeats are interleaved.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from bench.models import BENCH_CATEGORY, BENCH_KEYPOINTS, image_like
from bench.timing import summarize
from starmap_ros.core.geometry import quaternion_from_matrix, rotation_from_viewpoint, view_to_optical

WIDTH, HEIGHT = 640, 480
START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 100_000_000
IMAGE_TOPIC, DETECTIONS_TOPIC = "/camera/image_raw", "/detections"
GT_POSES, GT_KEYPOINTS = "/gt/poses", "/gt/keypoints"
TUNE_PARAM = "peak_threshold=0.01:0.50:0.01"  # 50 values


def write_bench_bag(path: Path, frames: int, objects: int = 2, seed: int = 0) -> Path:
    """An mcap bag of ``frames`` frames with ``objects`` boxes each and ground truth for every box."""
    from starmap_ros.bag import messages
    from starmap_ros.bag.writer import BagWriter
    from starmap_ros.ros.vision_msgs_types import vision_msgs_typestore

    rng = np.random.default_rng(seed)
    typestore = vision_msgs_typestore()
    names = [BENCH_CATEGORY] * objects
    with BagWriter(Path(path), typestore, "mcap") as writer:
        for topic, msgtype in (
            (IMAGE_TOPIC, "sensor_msgs/msg/Image"),
            (DETECTIONS_TOPIC, "vision_msgs/msg/Detection2DArray"),
            (GT_POSES, "geometry_msgs/msg/PoseArray"),
            (GT_KEYPOINTS, "sensor_msgs/msg/PointCloud2"),
        ):
            writer.add_topic(topic, msgtype)
        for i in range(frames):
            stamp = START_NS + i * PERIOD_NS
            hdr = messages.header(typestore, stamp)
            image = image_like(HEIGHT, WIDTH, seed + i)
            corners = rng.uniform([0, 0], [460, 300], (objects, 2))
            boxes = np.hstack([corners, corners + rng.uniform(100, 180, (objects, 2))])
            rotations = [
                rotation_from_viewpoint(rng.uniform(0, 2 * np.pi), rng.uniform(-0.2, 0.6), 0.0)
                for _ in range(objects)
            ]
            quaternions = [quaternion_from_matrix(view_to_optical(r)) for r in rotations]
            keypoints = []
            for box, rotation in zip(boxes, rotations):
                centre, side = (box[:2] + box[2:]) / 2, (box[2:] - box[:2]).max()
                xy = centre + side * (BENCH_KEYPOINTS @ rotation.T)[:, :2] * np.array([1.0, -1.0])
                keypoints.append((xy, np.ones(len(xy), bool), BENCH_KEYPOINTS))
            writer.write(IMAGE_TOPIC, stamp, messages.image(typestore, np.ascontiguousarray(image), hdr))
            writer.write(
                DETECTIONS_TOPIC, stamp + 1000, messages.detection_array(typestore, hdr, boxes, names)
            )
            writer.write(GT_POSES, stamp + 2000, messages.pose_array(typestore, hdr, quaternions))
            writer.write(GT_KEYPOINTS, stamp + 2000, messages.keypoint_cloud(typestore, hdr, keypoints))
    return Path(path)


def _run_options(model, threads: int):
    """The same offline-run options for the timed run and tune passes."""
    from starmap_ros.bag.run import RunOptions

    return RunOptions(model=str(model), threads=threads, overwrite=True, progress=False,
                      image_topic=IMAGE_TOPIC, detections_topic=DETECTIONS_TOPIC)


def _run_once(bag: Path, out: Path, model, threads: int) -> dict:
    from starmap_ros.bag.run import run_bag

    options = _run_options(model, threads)
    start = time.perf_counter()
    summary = run_bag(bag, out, None, options)
    wall = time.perf_counter() - start
    timing = summary["timing"]
    frames = int(summary["frames"]["processed"])
    # loop_s: the frame loop alone (read, crop, model, decode, write); wall_s adds opening and model loading
    return {
        "wall_s": wall,
        "loop_s": timing["wall_s"],
        "frames": frames,
        "model_s": timing["model_ms_per_frame"] * frames / 1e3,
    }


def _tune_once(bag: Path, out: Path, model, threads: int, param: str) -> dict:
    from starmap_ros.bag.tune import tune_bag

    options = _run_options(model, threads)
    gt_topics = {
        "pose_topic": GT_POSES,
        "keypoints_topic": GT_KEYPOINTS,
        "detections_topic": DETECTIONS_TOPIC,
    }
    start = time.perf_counter()
    result = tune_bag(bag, bag, [param], "acc_pi6", out, None, options, gt_topics, None, plots=False)
    return {"wall_s": time.perf_counter() - start, **result["timing"]}


def measure_bag_tools(model, folder: Path, threads: int, frames: int, repeats: int) -> dict:
    """Run and tune timings (see the module docstring) on a bag of ``frames`` frames, ``repeats`` times."""
    folder = Path(folder)
    bag = folder / "bench_bag"
    if bag.exists():
        shutil.rmtree(bag)
    write_bench_bag(bag, frames)
    runs, tunes, tunes_one = [], [], []
    for _ in range(repeats):
        runs.append(_run_once(bag, folder / "run_out", model, threads))
        tunes.append(_tune_once(bag, folder / "tune_out", model, threads, TUNE_PARAM))
        tunes_one.append(_tune_once(bag, folder / "tune1_out", model, threads, "peak_threshold=0.05"))
    return _summarise(runs, tunes, tunes_one, frames)


def _summarise(runs: list[dict], tunes: list[dict], tunes_one: list[dict], frames: int) -> dict:
    run_fps = [r["frames"] / r["loop_s"] for r in runs]
    bound_fps = [r["frames"] / r["model_s"] for r in runs]
    run_wall = summarize([r["wall_s"] for r in runs])
    tune_wall = summarize([t["wall_s"] for t in tunes])
    return {
        "frames": frames,
        "crops_per_frame": tunes[0]["crops"] / frames if frames else 0.0,
        "run": {
            "wall_s": run_wall,
            "frames_per_s": summarize(run_fps),
            "model_bound_frames_per_s": summarize(bound_fps),
            "share_of_model_bound": float(np.median(np.array(run_fps) / np.array(bound_fps))),
        },
        "tune": {
            "values": 50,
            "wall_s": tune_wall,
            "network_s": summarize([t["network_s"] for t in tunes]),
            "sweep_s": summarize([t["sweep_s"] for t in tunes]),
            "one_value_wall_s": summarize([t["wall_s"] for t in tunes_one]),
            "ratio_to_one_run": tune_wall["median"] / run_wall["median"],
        },
    }
