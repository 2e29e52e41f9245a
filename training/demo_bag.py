"""A demo rosbag2 bag: synthetic objects on the floor, filmed by a camera that moves on an arc around them.

    python -m training.demo_bag --out data/demo/demo_bag --storage mcap --seconds 5 --rate 10 --seed 0
    python -m training.demo_bag --out data/demo/turn_bag --motion turn --turn-deg 90 --objects 1

Scene: ``--objects`` procedural instances (``training.synthetic``) of distinct seen categories stand on a
ground plane (world frame: z up) in a row, each turned about z at random, in front of a procedural
background. Motion (``--motion``): ``orbit`` (default): the objects stand still and the camera circles them at
a fixed height, looking at the row's centre, through ``--arc-deg`` degrees over the bag; ``turn``: the camera
stands still (at the orbit's middle) and the first object turns about the world up axis through its centre by
``--turn-deg`` degrees over the bag, evenly (the same turn as ``training.sequences``' turn sequences, which
render through ``render_frames`` here). Rendering and annotations come from
``training.synthetic.scene.render_scene`` (no torch), so the ground truth is exact.

Topics (all with the image's header: stamp = frame time, frame_id ``camera_optical_frame``):
- ``/camera/image_raw`` sensor_msgs/Image rgb8 (``--width`` x ``--height``, default 320 x 240);
- ``/camera/camera_info`` sensor_msgs/CameraInfo (pinhole, no distortion);
- ``/detections`` vision_msgs/Detection2DArray (class_id = category name, score 1, the object's silhouette
  box), and/or ``/detections_table``, the box-table PointCloud2 (class_id = index in the category list that
  is printed and stored in the bag's metadata custom data as ``class_names``), chosen with ``--detections``;
- ``/gt/poses`` geometry_msgs/PoseArray: per detection, in order, the object's canonical frame in the optical
  frame (orientation) and its centre in metres-free scene units (position, optical frame);
- ``/gt/keypoints`` sensor_msgs/PointCloud2 keypoint records (``pointcloud.KEYPOINT_DTYPE``): object_index =
  detection index, keypoint_id = index in the category's keypoint list (the model's template order), u, v in
  image pixels, score 1 visible / 0 hidden, canview = canonical position, depth 0.
Objects whose silhouette is smaller than ``MIN_BOX_PX`` are not detected (and have no ground truth).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from starmap_ros.bag import messages
from starmap_ros.bag.writer import STORAGES, BagWriter, bag_typestore
from starmap_ros.core.geometry import quaternion_from_matrix, rot_z, view_to_optical

START_NS = 1_700_000_000_000_000_000
MIN_BOX_PX = 8.0
FRAME_ID = "camera_optical_frame"
TOPICS = {"image": "/camera/image_raw", "camera_info": "/camera/camera_info", "detections": "/detections",
          "box_table": "/detections_table", "gt_poses": "/gt/poses", "gt_keypoints": "/gt/keypoints"}
DEMO_CATEGORIES = ("chair", "car", "sofa", "diningtable", "tvmonitor", "bottle", "bus", "bicycle")
MOTIONS = ("orbit", "turn")


@dataclass(frozen=True)
class DemoConfig:
    """seconds x rate frames of width x height px; objects in a row spaced ``spacing`` object sizes apart;
    camera at ``radius`` and ``height`` (object sizes: each object's largest side is 1), horizontal field of
    view ``fov_deg``; motion ``orbit`` (the camera sweeps ``arc_deg`` degrees) or ``turn`` (still camera, the
    first object turns by ``turn_deg`` degrees about the world up axis); image noise sigma ``noise`` (grey
    levels)."""

    seconds: float = 5.0
    rate: float = 10.0
    width: int = 320
    height: int = 240
    objects: int = 3
    spacing: float = 1.3
    radius: float = 3.1
    camera_height: float = 1.6
    fov_deg: float = 62.0
    arc_deg: float = 50.0
    noise: float = 2.0
    seed: int = 0
    detections: str = "vision_msgs"
    motion: str = "orbit"
    turn_deg: float = 90.0

    def __post_init__(self) -> None:
        if not (self.seconds > 0 and self.rate > 0 and self.width >= 32 and self.height >= 32):
            raise ValueError("--seconds and --rate must be > 0 and the image at least 32 x 32 px")
        if not 1 <= self.objects <= len(DEMO_CATEGORIES):
            raise ValueError(f"--objects must be 1-{len(DEMO_CATEGORIES)}")
        if self.detections not in ("vision_msgs", "box_table", "both"):
            raise ValueError("--detections must be vision_msgs, box_table or both")
        if self.motion not in MOTIONS:
            raise ValueError(f"--motion must be one of {MOTIONS}, got {self.motion!r}")
        if not (np.isfinite(self.arc_deg) and np.isfinite(self.turn_deg)):
            raise ValueError("--arc-deg and --turn-deg must be finite")

    @property
    def frames(self) -> int:
        return max(1, int(round(self.seconds * self.rate)))


def world_to_view(camera_position, target) -> np.ndarray:
    """(3, 3) rotation world -> view frame (x right, y up, z toward the camera) of a camera looking at
    ``target`` from ``camera_position`` (world frame, z up)."""
    forward = np.asarray(target, float) - np.asarray(camera_position, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.stack([right, up, -forward])


def build_scene(config: DemoConfig):
    """The objects: (instance, world rotation (3, 3), world position (3,)) each, and the class list."""
    from training.synthetic.categories import build_instance

    rng = np.random.default_rng(config.seed)
    categories = [str(c) for c in rng.choice(DEMO_CATEGORIES, size=config.objects, replace=False)]
    placed = []
    for k, category in enumerate(categories):
        instance = build_instance(category, int(rng.integers(0, 2**31 - 1)))
        yaw = rng.uniform(0.0, 2 * np.pi)
        x = (k - (config.objects - 1) / 2.0) * config.spacing
        bottom = float(instance.vertices()[:, 2].min())
        placed.append((instance, rot_z(yaw), np.array([x, rng.uniform(-0.3, 0.3), -bottom])))
    return placed, categories


def camera_pose(config: DemoConfig, index: int, centre_azimuth: float) -> tuple[np.ndarray, np.ndarray]:
    """(world -> view rotation, camera position) of frame ``index`` on the arc around ``centre_azimuth``
    (radians, measured from -y toward +x: 0 looks at the objects' fronts if they were not turned); the turn
    motion keeps the camera at ``centre_azimuth``."""
    t = index / max(config.frames - 1, 1)
    sweep = np.deg2rad(config.arc_deg) if config.motion == "orbit" else 0.0
    azimuth = centre_azimuth + sweep * (t - 0.5)
    position = np.array([config.radius * np.sin(azimuth), -config.radius * np.cos(azimuth),
                         config.camera_height])
    return world_to_view(position, [0.0, 0.0, 0.35]), position


def scene_at(config: DemoConfig, placed, index: int):
    """The objects of frame ``index`` (as ``build_scene`` places them): for the turn motion, the first one turned
    about the world z axis (through its centre) by index / (frames - 1) of ``turn_deg``; else ``placed``."""
    if config.motion != "turn":
        return placed
    instance, rotation, position = placed[0]
    turn = np.deg2rad(config.turn_deg) * index / max(config.frames - 1, 1)
    return [(instance, rot_z(turn) @ rotation, position), *placed[1:]]


def render_frame(config: DemoConfig, placed, rotation_wv, position, background, renderer):
    """Render one frame: (image, records, kept object indices, camera, view-frame rotations per object)."""
    from training.synthetic.renderer import Camera
    from training.synthetic.scene import SceneObject, render_scene

    focal = config.width / 2.0 / np.tan(np.deg2rad(config.fov_deg) / 2.0)
    cx, cy = (config.width - 1) / 2.0, (config.height - 1) / 2.0
    camera = Camera(config.width, config.height, float(focal), cx, cy)
    objects = [SceneObject(inst, rotation_wv @ r_world, rotation_wv @ (p_world - position))
               for inst, r_world, p_world in placed]
    image, records, _ = render_scene(objects, camera, background, renderer=renderer)
    kept = [i for i, r in enumerate(records)
            if r.extra["visible_pixels"] > 0 and max(r.box[2] - r.box[0], r.box[3] - r.box[1]) >= MIN_BOX_PX]
    return image, records, kept, camera, [o.rotation for o in objects]


@dataclass(frozen=True)
class RenderedFrame:
    """One frame of ``render_frames``: its index, stamp (ns), the noisy RGB image (H, W, 3) uint8, the scene
    records (``render_scene``'s, one per object in scene order), kept: the indices of the detected objects, the
    pinhole camera, rotations: per object canonical -> view frame (3, 3) (view frame: x right, y up, z toward
    the camera), and the camera's world -> view rotation (3, 3)."""

    index: int
    stamp_ns: int
    image: np.ndarray
    records: list
    kept: list
    camera: object
    rotations: list
    camera_rotation: np.ndarray


def render_frames(config: DemoConfig, placed) -> Iterator[RenderedFrame]:
    """Render every frame of the bag (``build_scene``'s ``placed``) with its motion, background and noise.

    The draw order (background, then the camera's centre azimuth from seed + 1; the noise from seed + 2) is the
    demo bag's, so a bag and ``training.sequences`` render the same frames for the same settings. The renderer
    is closed when the generator ends or is closed (use ``contextlib.closing``).
    """
    from training.synthetic.renderer import Renderer
    from training.synthetic.textures import random_background, texture_pool

    rng = np.random.default_rng(config.seed + 1)
    background = random_background(rng, config.height, config.width)
    centre_azimuth = float(rng.uniform(-0.4, 0.4))
    noise_rng = np.random.default_rng(config.seed + 2)
    period_ns = int(round(1e9 / config.rate))
    renderer = Renderer(texture_pool())
    try:
        for index in range(config.frames):
            rotation_wv, position = camera_pose(config, index, centre_azimuth)
            image, records, kept, camera, rotations = render_frame(
                config, scene_at(config, placed, index), rotation_wv, position, background, renderer)
            noisy = image.astype(np.float32) + noise_rng.normal(0.0, config.noise, image.shape)
            yield RenderedFrame(index, START_NS + index * period_ns, np.clip(noisy + 0.5, 0, 255).astype(np.uint8),
                                records, kept, camera, rotations, rotation_wv)
    finally:
        renderer.close()


def _keypoint_rows(record) -> tuple:
    """(xy (K, 2), visible (K,), canonical (K, 3)) in the category's full keypoint order (the template's)."""
    from training.synthetic.categories import get_category

    names = get_category(record.category).keypoint_names
    k = len(names)
    xy, visible, canonical = np.zeros((k, 2)), np.zeros(k, bool), np.zeros((k, 3))
    arrays = record.arrays()
    for j, name in enumerate(record.keypoint_names):
        i = names.index(name)
        xy[i], visible[i], canonical[i] = arrays["xy"][j], arrays["visible"][j], arrays["canonical"][j]
    return xy, visible, canonical


def _declare(writer, config: DemoConfig) -> None:
    writer.add_topic(TOPICS["image"], "sensor_msgs/msg/Image")
    writer.add_topic(TOPICS["camera_info"], "sensor_msgs/msg/CameraInfo")
    if config.detections in ("vision_msgs", "both"):
        writer.add_topic(TOPICS["detections"], "vision_msgs/msg/Detection2DArray")
    if config.detections in ("box_table", "both"):
        writer.add_topic(TOPICS["box_table"], "sensor_msgs/msg/PointCloud2")
    writer.add_topic(TOPICS["gt_poses"], "geometry_msgs/msg/PoseArray")
    writer.add_topic(TOPICS["gt_keypoints"], "sensor_msgs/msg/PointCloud2")


def _write_frame(writer, typestore, config, frame: RenderedFrame, categories) -> None:
    records, kept, stamp = frame.records, frame.kept, frame.stamp_ns
    ts = typestore
    hdr = messages.header(ts, stamp, FRAME_ID)
    writer.write(TOPICS["camera_info"], stamp, messages.camera_info(ts, hdr, config.width, config.height,
                                                                    frame.camera.intrinsics()))
    writer.write(TOPICS["image"], stamp, messages.image(ts, frame.image, hdr))
    boxes = np.array([records[i].box for i in kept], dtype=np.float64).reshape(-1, 4)
    names = [records[i].category for i in kept]
    if config.detections in ("vision_msgs", "both"):
        writer.write(TOPICS["detections"], stamp, messages.detection_array(ts, hdr, boxes, names))
    if config.detections in ("box_table", "both"):
        writer.write(TOPICS["box_table"], stamp,
                     messages.box_table(ts, hdr, boxes, [categories.index(n) for n in names]))
    quats = [quaternion_from_matrix(view_to_optical(frame.rotations[i])) for i in kept]
    positions = [np.diag([1.0, -1.0, -1.0]) @ np.asarray(records[i].extra["translation"]) for i in kept]
    writer.write(TOPICS["gt_poses"], stamp, messages.pose_array(ts, hdr, quats, positions))
    writer.write(TOPICS["gt_keypoints"], stamp,
                 messages.keypoint_cloud(ts, hdr, [_keypoint_rows(records[i]) for i in kept]))


def write_demo_bag(out, storage: str = "mcap", config: DemoConfig | None = None, overwrite: bool = False,
                   progress: bool = True) -> dict:
    """Render and write the demo bag to ``out`` (atomically); returns a summary (frames, objects, classes)."""
    config = config or DemoConfig()
    placed, categories = build_scene(config)
    typestore = bag_typestore()
    detected = 0
    bar = _bar(config.frames, progress)
    try:
        with BagWriter(out, typestore, storage, overwrite=overwrite) as writer, \
                closing(render_frames(config, placed)) as frames:
            _declare(writer, config)
            writer.set_custom_data("class_names", ",".join(categories))
            for frame in frames:
                _write_frame(writer, typestore, config, frame, categories)
                detected += len(frame.kept)
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return {"out": str(out), "storage": storage, "frames": config.frames, "objects": detected,
            "categories": categories, "class_names": ",".join(categories), "motion": config.motion}


def _bar(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="demo bag", leave=False)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Write a synthetic demo rosbag2 bag (images, detections, "
                                                 "camera info, ground truth) for starmap-bag.")
    parser.add_argument("--out", type=Path, required=True, help="bag directory to create")
    parser.add_argument("--storage", choices=STORAGES, default="mcap", help="rosbag2 storage plugin")
    parser.add_argument("--seconds", type=float, default=5.0, help="length of the bag in seconds")
    parser.add_argument("--rate", type=float, default=10.0, help="frames per second")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scene, camera path and noise")
    parser.add_argument("--width", type=int, default=320, help="image width in pixels")
    parser.add_argument("--height", type=int, default=240, help="image height in pixels")
    parser.add_argument("--objects", type=int, default=3, help="objects in the scene (distinct categories)")
    parser.add_argument("--motion", choices=MOTIONS, default="orbit",
                        help="orbit: still objects, the camera sweeps --arc-deg around them; turn: still camera, "
                             "the first object turns by --turn-deg about the world up axis")
    parser.add_argument("--arc-deg", type=float, default=DemoConfig.arc_deg,
                        help="orbit: the camera's sweep over the bag in degrees")
    parser.add_argument("--turn-deg", type=float, default=DemoConfig.turn_deg,
                        help="turn: the first object's turn over the bag in degrees")
    parser.add_argument("--detections", choices=("vision_msgs", "box_table", "both"), default="vision_msgs",
                        help="detection topics to write: /detections (vision_msgs), /detections_table (box "
                             "table PointCloud2) or both")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing bag at --out")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        config = DemoConfig(seconds=args.seconds, rate=args.rate, width=args.width, height=args.height,
                            objects=args.objects, arc_deg=args.arc_deg, seed=args.seed, detections=args.detections,
                            motion=args.motion, turn_deg=args.turn_deg)
        summary = write_demo_bag(args.out, args.storage, config, args.overwrite, not args.quiet)
    except ValueError as error:
        parser.error(str(error))
    print(f"wrote {summary['out']} ({summary['storage']}, {summary['motion']}): {summary['frames']} frames, "
          f"{summary['objects']} "
          f"detections; categories {summary['categories']} (box-table class ids: class_names "
          f"\"{summary['class_names']}\")")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
