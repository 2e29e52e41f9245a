"""Tiny synthetic bags for the bag-tool tests: red blobs in boxes (peaks for the tiny model), detections as
vision_msgs or a box table, ground-truth poses and keypoints, and ways to break a bag on purpose."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from starmap_ros.bag import messages
from starmap_ros.bag.writer import BagWriter
from starmap_ros.core.geometry import quaternion_from_matrix, rotation_from_viewpoint, view_to_optical
from starmap_ros.ros.vision_msgs_types import vision_msgs_typestore
from test.runtime.tiny_model import build_tiny_model

WIDTH, HEIGHT = 128, 96
PERIOD_NS = 100_000_000
START_NS = 1_700_000_000_000_000_000
IMAGE_TOPIC, DETECTIONS_TOPIC = "/camera/image_raw", "/detections"
GT_POSES, GT_KEYPOINTS, CAMERA_INFO = "/gt/poses", "/gt/keypoints", "/camera/camera_info"


@dataclass
class Scene:
    """What a generated frame holds: the image, its boxes, and ground truth per box."""

    stamp_ns: int
    image: np.ndarray
    boxes: np.ndarray
    class_ids: list
    quaternions: list
    keypoints: list = field(default_factory=list)


def tiny_model(directory) -> Path:
    return build_tiny_model(Path(directory) / "tiny.onnx", 64, 16)


def make_scenes(frames: int = 6, seed: int = 0, objects: int = 2) -> list[Scene]:
    """Deterministic frames: dark noise, ``objects`` boxes per frame with 6 red blobs each."""
    rng = np.random.default_rng(seed)
    scenes = []
    for i in range(frames):
        img = (rng.random((HEIGHT, WIDTH, 3)) * 40).astype(np.uint8)
        boxes, quats, kps = [], [], []
        for k in range(objects):
            x0, y0 = 8 + 60 * k + rng.integers(0, 6), 20 + rng.integers(0, 20)
            w, h = 44, 44
            # 8 of the 9 cells of a 3x3 grid (blobs far enough apart to stay separate peaks)
            cells = rng.permutation(9)[:8]
            xy = np.stack([x0 + 8 + 14 * (cells % 3), y0 + 8 + 14 * (cells // 3)], axis=1).astype(float)
            xy += rng.integers(-2, 3, size=xy.shape)
            visible = rng.random(8) > 0.25
            for (u, v), vis in zip(xy.astype(int), visible):
                if vis:
                    img[v - 2:v + 3, u - 2:u + 3] = (255, rng.integers(0, 255), rng.integers(0, 255))
            boxes.append([x0, y0, x0 + w, y0 + h])
            rotation = rotation_from_viewpoint(rng.uniform(0, 2 * np.pi), rng.uniform(-0.3, 0.6), 0.0)
            quats.append(quaternion_from_matrix(view_to_optical(rotation)))
            kps.append((xy, visible, np.zeros((8, 3))))
        scenes.append(Scene(START_NS + i * PERIOD_NS, img, np.array(boxes, float), ["box"] * objects, quats,
                            kps))
    return scenes


def write_bag(path, scenes, storage: str = "mcap", detections: str = "vision_msgs", image_kind: str = "raw",
              stamp_order=None, ground_truth: bool = True, camera_info: bool = False) -> Path:
    """Write ``scenes`` as a bag. detections: "vision_msgs", "box_table" (class id 0) or "none".
    stamp_order: optional permutation applied to header stamps (to make them run backwards)."""
    typestore = vision_msgs_typestore()
    path = Path(path)
    with BagWriter(path, typestore, storage) as writer:
        image_type = "sensor_msgs/msg/Image" if image_kind == "raw" else "sensor_msgs/msg/CompressedImage"
        writer.add_topic(IMAGE_TOPIC, image_type)
        if detections == "vision_msgs":
            writer.add_topic(DETECTIONS_TOPIC, "vision_msgs/msg/Detection2DArray")
        elif detections == "box_table":
            writer.add_topic(DETECTIONS_TOPIC, "sensor_msgs/msg/PointCloud2")
        if ground_truth:
            writer.add_topic(GT_POSES, "geometry_msgs/msg/PoseArray")
            writer.add_topic(GT_KEYPOINTS, "sensor_msgs/msg/PointCloud2")
        if camera_info:
            writer.add_topic(CAMERA_INFO, "sensor_msgs/msg/CameraInfo")
        for i, scene in enumerate(scenes):
            log_ns = START_NS + i * PERIOD_NS
            stamp = scenes[stamp_order[i]].stamp_ns if stamp_order is not None else scene.stamp_ns
            hdr = messages.header(typestore, stamp)
            if camera_info:
                k = [[WIDTH, 0, WIDTH / 2], [0, WIDTH, HEIGHT / 2], [0, 0, 1]]
                writer.write(CAMERA_INFO, log_ns, messages.camera_info(typestore, hdr, WIDTH, HEIGHT, k))
            if image_kind == "raw":
                writer.write(IMAGE_TOPIC, log_ns, messages.image(typestore, scene.image, hdr))
            else:
                png = messages.compressed_image(typestore, scene.image, hdr, "png")
                writer.write(IMAGE_TOPIC, log_ns, png)
            if detections == "vision_msgs":
                writer.write(DETECTIONS_TOPIC, log_ns + 1000,
                             messages.detection_array(typestore, hdr, scene.boxes, scene.class_ids))
            elif detections == "box_table":
                writer.write(DETECTIONS_TOPIC, log_ns + 1000,
                             messages.box_table(typestore, hdr, scene.boxes, [0] * len(scene.boxes)))
            if ground_truth:
                writer.write(GT_POSES, log_ns + 2000, messages.pose_array(typestore, hdr, scene.quaternions))
                writer.write(GT_KEYPOINTS, log_ns + 2000,
                             messages.keypoint_cloud(typestore, hdr, scene.keypoints))
    return path


def storage_file(bag_dir) -> Path:
    """The one storage file of a bag directory written by ``write_bag``."""
    (found,) = [p for p in Path(bag_dir).iterdir() if p.suffix in (".mcap", ".db3")]
    return found
