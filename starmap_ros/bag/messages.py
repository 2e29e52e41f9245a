"""rosbags message builders for bags this package writes (the demo bag, test bags, ground truth).

All builders take a rosbags typestore (``reader.build_typestore`` or
``vision_msgs_types.vision_msgs_typestore``) and return its message dataclasses. Stamps are integer
nanoseconds; boxes are (x_min, y_min, x_max, y_max) in image pixels; orientations are quaternions
(x, y, z, w) of the object's canonical frame in the optical frame.
"""

from __future__ import annotations

import numpy as np

from starmap_ros.ros.image_codec import array_to_image, compress_image
from starmap_ros.ros.pointcloud import BOX_TABLE_DTYPE, KEYPOINT_DTYPE, structured_to_pointcloud2

ZERO_QUATERNION = (0.0, 0.0, 0.0, 0.0)


def header(typestore, stamp_ns: int, frame_id: str = "camera_optical_frame"):
    """std_msgs/Header with the stamp in nanoseconds."""
    types = typestore.types
    stamp = types["builtin_interfaces/msg/Time"](sec=int(stamp_ns) // 1_000_000_000,
                                                 nanosec=int(stamp_ns) % 1_000_000_000)
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def image(typestore, rgb: np.ndarray, hdr, encoding: str = "rgb8"):
    """sensor_msgs/Image from an RGB uint8 (H, W, 3) array, written in ``encoding`` (rgb8 or bgr8)."""
    pixels = rgb if encoding == "rgb8" else np.ascontiguousarray(rgb[:, :, ::-1])
    return array_to_image(pixels, encoding, hdr, typestore.types["sensor_msgs/msg/Image"])


def compressed_image(typestore, rgb: np.ndarray, hdr, fmt: str = "png"):
    """sensor_msgs/CompressedImage (png is lossless, jpeg is not) from an RGB uint8 array."""
    return compress_image(rgb, hdr, typestore.types["sensor_msgs/msg/CompressedImage"], fmt)


def detection_array(typestore, hdr, boxes, class_ids, scores=None, ids=None):
    """vision_msgs/Detection2DArray (4.x layout) with one detection per box, one hypothesis each; ``ids``
    the detections' id strings (default "" each)."""
    types = typestore.types
    scores = np.ones(len(boxes)) if scores is None else scores
    ids = [""] * len(boxes) if ids is None else [str(i) for i in ids]
    detections = []
    corners = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    for (x0, y0, x1, y1), class_id, score, detection_id in zip(corners, class_ids, scores, ids):
        middle = types["vision_msgs/msg/Point2D"](x=float(x0 + x1) / 2.0, y=float(y0 + y1) / 2.0)
        center = types["vision_msgs/msg/Pose2D"](position=middle, theta=0.0)
        bbox = types["vision_msgs/msg/BoundingBox2D"](center=center, size_x=float(x1 - x0),
                                                      size_y=float(y1 - y0))
        hypothesis = types["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=types["vision_msgs/msg/ObjectHypothesis"](class_id=str(class_id), score=float(score)),
            pose=_pose_with_covariance(types))
        detections.append(types["vision_msgs/msg/Detection2D"](header=hdr, results=[hypothesis], bbox=bbox,
                                                               id=detection_id))
    return types["vision_msgs/msg/Detection2DArray"](header=hdr, detections=detections)


def detection3d_array(typestore, frame, boxes, hdr, camera, sizes=None, confidence=None, covariance=None):
    """vision_msgs/Detection3DArray of a pipeline FrameResult, as the node's ``~/detections``
    (``detection3d_messages.detection3d_array_message``; vision_msgs must be registered in ``typestore``)."""
    from starmap_ros.ros.detection3d_messages import detection3d_array_message

    return detection3d_array_message(frame, boxes, hdr, camera, sizes, confidence, covariance,
                                     types=typestore.types)


def _pose_with_covariance(types):
    origin = types["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0)
    identity = types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    pose = types["geometry_msgs/msg/Pose"](position=origin, orientation=identity)
    return types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))


def box_table(typestore, hdr, boxes, class_ids, scores=None):
    """A box-table sensor_msgs/PointCloud2 (``BOX_TABLE_DTYPE``); class ids must be integers."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    table = np.zeros(boxes.shape[0], dtype=BOX_TABLE_DTYPE)
    for i, name in enumerate(("x_min", "y_min", "x_max", "y_max")):
        table[name] = boxes[:, i]
    table["score"] = 1.0 if scores is None else scores
    table["class_id"] = [int(c) for c in class_ids]
    return cloud(typestore, table, hdr)


def cloud(typestore, table: np.ndarray, hdr):
    """sensor_msgs/PointCloud2 of a structured array."""
    types = typestore.types
    return structured_to_pointcloud2(table, hdr, types["sensor_msgs/msg/PointCloud2"],
                                     types["sensor_msgs/msg/PointField"])


def keypoint_cloud(typestore, hdr, objects):
    """Ground-truth keypoints as a KEYPOINT_DTYPE PointCloud2. ``objects``: per detection (in order) a tuple
    (xy (K, 2) image px, visible (K,) bool, canonical (K, 3)); keypoint_id = template index, score 1 for a
    visible keypoint and 0 for a hidden one, depth 0 and x, y, z 0 (ground truth has no camera-frame points)."""
    rows = []
    for index, (xy, visible, canonical) in enumerate(objects):
        table = np.zeros(len(xy), dtype=KEYPOINT_DTYPE)
        table["object_index"] = index
        table["keypoint_id"] = np.arange(len(xy))
        if len(xy):
            table["u"], table["v"] = np.asarray(xy, dtype=np.float64).T
            table["canview_x"], table["canview_y"], table["canview_z"] = np.asarray(canonical, np.float64).T
        table["score"] = np.asarray(visible, dtype=np.float32)
        rows.append(table)
    return cloud(typestore, np.concatenate(rows) if rows else np.zeros(0, KEYPOINT_DTYPE), hdr)


def pose_array(typestore, hdr, quaternions, positions=None):
    """geometry_msgs/PoseArray, one pose per quaternion (x, y, z, w); positions (N, 3) default 0."""
    types = typestore.types
    positions = np.zeros((len(quaternions), 3)) if positions is None else np.asarray(positions, np.float64)
    poses = []
    for (x, y, z, w), (px, py, pz) in zip(quaternions, positions):
        position = types["geometry_msgs/msg/Point"](x=float(px), y=float(py), z=float(pz))
        orientation = types["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w))
        poses.append(types["geometry_msgs/msg/Pose"](position=position, orientation=orientation))
    return types["geometry_msgs/msg/PoseArray"](header=hdr, poses=poses)


def camera_info(typestore, hdr, width: int, height: int, intrinsics):
    """sensor_msgs/CameraInfo of a distortion-free pinhole with the 3x3 camera matrix ``intrinsics`` (px)."""
    types = typestore.types
    k = np.asarray(intrinsics, dtype=np.float64).reshape(3, 3)
    p = np.hstack([k, np.zeros((3, 1))])
    roi = types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                    do_rectify=False)
    return types["sensor_msgs/msg/CameraInfo"](
        header=hdr, height=int(height), width=int(width), distortion_model="plumb_bob", d=np.zeros(5),
        k=k.reshape(-1), r=np.eye(3).reshape(-1), p=p.reshape(-1), binning_x=0, binning_y=0, roi=roi)
