"""Pipeline results -> ROS messages: keypoint PointCloud2, PoseStamped, PoseArray, MarkerArray, debug image.

Every message takes the image's header, so poses are in the image's optical frame (x right, y down,
z forward).
Orientation: the object's canonical frame in the optical frame (``ObjectResult.quaternion``, x, y, z, w).
``PoseArray`` has one pose per input detection, in order; a detection without an estimate has the zero
quaternion (0, 0, 0, 0), which is not a rotation and marks "no estimate" for consumers. The keypoint cloud's
x, y, z put each keypoint on its pixel ray at the object's depth (the same depth as the position below).

Position: on the ray through the box centre. Without camera intrinsics the camera is assumed to be a pinhole
with focal length = image width in pixels (about 53 degrees horizontal field of view) and the principal point
at the image centre. The point lies at unit depth (z = 1) unless the intrinsics come from camera_info and the
category's real size is known (``object_sizes``): then z = fx * size / (scale * crop side px), because the
solver's scale maps the canonical frame (largest side 1) to crop-side units. For a perspective crop that
figure is the distance along the box-centre ray (the virtual camera's axis), and the point is put there.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from starmap_ros.ros.image_codec import array_to_image
from starmap_ros.ros.pointcloud import KEYPOINT_DTYPE, structured_to_pointcloud2
from starmap_ros.runtime.results import FrameResult, ObjectResult

NO_ESTIMATE_QUATERNION = (0.0, 0.0, 0.0, 0.0)
_AXIS_COLOURS = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))  # x red, y green, z blue


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics in pixels: focal lengths fx, fy and principal point cx, cy; ``from_camera_info`` marks
    real calibration (metric positions allowed)."""

    fx: float
    fy: float
    cx: float
    cy: float
    calibrated: bool = False

    @classmethod
    def assumed(cls, image_shape) -> PinholeCamera:
        """The fallback camera for an (H, W) image: f = W, principal point at the centre."""
        height, width = image_shape[:2]
        return cls(float(width), float(width), (width - 1) / 2.0, (height - 1) / 2.0, False)

    @classmethod
    def from_camera_info(cls, msg) -> PinholeCamera:
        """From sensor_msgs/CameraInfo's K (row-major 3x3); raises ValueError for an uncalibrated (zero) K."""
        k = np.asarray(msg.k, dtype=np.float64).reshape(-1)
        if k.size != 9 or not np.all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0:
            raise ValueError(f"camera_info K {k.tolist()} has no positive focal lengths: calibrate the "
                             f"camera or set use_camera_info false")
        return cls(float(k[0]), float(k[4]), float(k[2]), float(k[5]), True)

    def ray(self, u: float, v: float) -> np.ndarray:
        """(3,) direction through image pixel (u, v) with z = 1, optical frame."""
        return np.array([(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0])


def object_position(obj: ObjectResult, camera: PinholeCamera, object_size_m: float | None = None
                    ) -> np.ndarray:
    """(3,) position in the optical frame: box-centre ray at unit depth, or metric (see the module doc).

    Affine crop: metric z = fx * size / (scale * side). Perspective crop (``transform.virtual_rotation``
    R_v set): the side is in virtual-camera pixels, so the same formula is the distance along the virtual
    optical axis, i.e. along the (undistorted) box-centre ray ``R_v^T e_z``; the point is placed on that ray
    at that distance (unit depth: on the same ray at z = 1).
    """
    transform = obj.transform
    metric = bool(object_size_m and camera.calibrated and obj.scale and obj.scale > 0 and transform is not None)
    distance = camera.fx * float(object_size_m) / (obj.scale * transform.side) if metric else None
    virtual = getattr(transform, "virtual_rotation", None)  # None: affine crop (or no crop)
    if virtual is not None:
        axis = np.asarray(virtual, dtype=np.float64)[2]  # the virtual z axis in real optical coordinates
        return distance * axis if metric else axis / axis[2]
    u, v = (obj.box[0] + obj.box[2]) / 2.0, (obj.box[1] + obj.box[3]) / 2.0
    return (distance if metric else 1.0) * camera.ray(float(u), float(v))


def _size_for(obj: ObjectResult, sizes: dict | None) -> float | None:
    return (sizes or {}).get(obj.category)


def keypoint_points(obj: ObjectResult, camera: PinholeCamera, object_size_m: float | None = None
                    ) -> np.ndarray:
    """(K, 3) optical-frame points of an object's keypoints: each pixel's ray scaled to the object's depth
    (``object_position``'s z: metres with metric depth, else 1)."""
    depth = float(object_position(obj, camera, object_size_m)[2])
    xy = np.asarray(obj.keypoints_xy, dtype=np.float64).reshape(-1, 2)
    rays = np.stack([(xy[:, 0] - camera.cx) / camera.fx, (xy[:, 1] - camera.cy) / camera.fy,
                     np.ones(xy.shape[0])], axis=1)
    return depth * rays


def keypoint_table(frame: FrameResult, camera: PinholeCamera | None = None, sizes: dict | None = None
                   ) -> np.ndarray:
    """All keypoints of a frame as a KEYPOINT_DTYPE array, objects in detection order.

    x, y, z: ``keypoint_points`` with ``camera`` (None: ``PinholeCamera.assumed`` of the frame's image shape)
    and the category sizes in metres (``object_sizes``; None: unit depth).
    """
    camera = camera if camera is not None else PinholeCamera.assumed(frame.image_shape)
    rows = []
    for obj in frame.objects:
        table = np.zeros(obj.num_keypoints, dtype=KEYPOINT_DTYPE)
        table["object_index"] = obj.detection_index
        table["keypoint_id"] = obj.keypoint_ids
        if obj.num_keypoints:
            table["u"], table["v"] = obj.keypoints_xy[:, 0], obj.keypoints_xy[:, 1]
            table["canview_x"], table["canview_y"], table["canview_z"] = obj.canview.T
            table["x"], table["y"], table["z"] = keypoint_points(obj, camera, _size_for(obj, sizes)).T
        table["score"] = obj.keypoint_scores
        table["depth"] = obj.depth
        rows.append(table)
    return np.concatenate(rows) if rows else np.zeros(0, dtype=KEYPOINT_DTYPE)


def keypoints_message(frame: FrameResult, header, camera: PinholeCamera | None = None, sizes: dict | None = None):
    """sensor_msgs/PointCloud2 with one KEYPOINT_DTYPE point per keypoint (``keypoint_table``)."""
    return structured_to_pointcloud2(keypoint_table(frame, camera, sizes), header)


def _pose(position, quaternion):
    from geometry_msgs.msg import Point, Pose, Quaternion

    x, y, z, w = (float(q) for q in quaternion)
    return Pose(position=Point(x=float(position[0]), y=float(position[1]), z=float(position[2])),
                orientation=Quaternion(x=x, y=y, z=z, w=w))


def pose_stamped_messages(frame: FrameResult, header, camera: PinholeCamera, sizes: dict | None = None
                          ) -> list:
    """geometry_msgs/PoseStamped for each object with an estimate, in detection order."""
    from geometry_msgs.msg import PoseStamped

    return [PoseStamped(header=header,
                        pose=_pose(object_position(o, camera, _size_for(o, sizes)), o.quaternion))
            for o in frame.objects if o.has_estimate]


def pose_array_message(frame: FrameResult, header, camera: PinholeCamera, sizes: dict | None = None):
    """geometry_msgs/PoseArray, one pose per detection; (0, 0, 0, 0) orientation = no estimate."""
    from geometry_msgs.msg import PoseArray

    poses = [_pose(object_position(o, camera, _size_for(o, sizes)),
                   o.quaternion if o.has_estimate else NO_ESTIMATE_QUATERNION) for o in frame.objects]
    return PoseArray(header=header, poses=poses)


def marker_array_message(frame: FrameResult, header, camera: PinholeCamera, sizes: dict | None = None):
    """visualization_msgs/MarkerArray: a DELETEALL, then per estimate an axis triad (LINE_LIST, x red,
    y green, z blue, length 0.3 x depth) and per object its keypoints on their rays at the object's depth."""
    from geometry_msgs.msg import Point
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray

    markers = [Marker(header=header, action=Marker.DELETEALL)]
    for obj in frame.objects:
        position = object_position(obj, camera, _size_for(obj, sizes))
        length = 0.3 * float(position[2])
        if obj.has_estimate:
            axes = Marker(header=header, ns="starmap_axes", id=obj.detection_index, type=Marker.LINE_LIST,
                          action=Marker.ADD, pose=_pose(position, obj.quaternion))
            axes.scale.x = 0.02 * length
            for k, rgb in enumerate(_AXIS_COLOURS):
                tip = [0.0, 0.0, 0.0]
                tip[k] = length
                axes.points += [Point(), Point(x=tip[0], y=tip[1], z=tip[2])]
                axes.colors += [ColorRGBA(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0)] * 2
            markers.append(axes)
        if obj.num_keypoints:
            dots = Marker(header=header, ns="starmap_keypoints", id=obj.detection_index,
                          type=Marker.SPHERE_LIST, action=Marker.ADD,
                          pose=_pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
            dots.scale.x = dots.scale.y = dots.scale.z = 0.05 * length
            dots.color = ColorRGBA(r=1.0, g=1.0, b=0.0, a=1.0)
            for p in keypoint_points(obj, camera, _size_for(obj, sizes)):
                dots.points.append(Point(x=float(p[0]), y=float(p[1]), z=float(p[2])))
            markers.append(dots)
    return MarkerArray(markers=markers)


def _box_colour(obj: ObjectResult) -> tuple[int, int, int]:
    if obj.has_estimate:
        return (0, 200, 0)
    return (255, 60, 60) if obj.status.startswith("rejected_box") else (255, 160, 0)


def debug_label(obj: ObjectResult) -> str:
    """The text drawn above an object's box: index, category, status, and its orientation confidence
    (``c=0.83``, P(error < 30 deg)) and track id when the refiner set them."""
    label = f"{obj.detection_index}:{obj.category or '?'} {obj.status}"
    if obj.confidence is not None:
        label += f" c={obj.confidence:.2f}"
    if obj.track_id is not None:
        label += f" t{obj.track_id}"
    return label


def draw_debug_image(image: np.ndarray, frame: FrameResult) -> np.ndarray:
    """A copy of the RGB (H, W, 3) image with boxes (green: estimate, orange: none, including one hidden by
    min_confidence, red: rejected), ``debug_label`` above each box, keypoints (yellow; white ring when a
    template id was assigned) and the object's axes projected along the optical x/y (x red, y green, z
    blue)."""
    canvas = np.ascontiguousarray(image, dtype=np.uint8).copy()
    for obj in frame.objects:
        if not np.all(np.isfinite(obj.box)):
            continue
        x0, y0, x1, y1 = (int(round(c)) for c in obj.box)
        cv2.rectangle(canvas, (x0, y0), (x1, y1), _box_colour(obj), 2)
        cv2.putText(canvas, debug_label(obj), (x0, max(y0 - 4, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _box_colour(obj), 1)
        for (u, v), kid in zip(obj.keypoints_xy, obj.keypoint_ids):
            centre = (int(round(u)), int(round(v)))
            cv2.circle(canvas, centre, 3, (255, 255, 0), -1)
            if kid >= 0:
                cv2.circle(canvas, centre, 5, (255, 255, 255), 1)
        if obj.has_estimate:
            origin = np.array([(obj.box[0] + obj.box[2]) / 2.0, (obj.box[1] + obj.box[3]) / 2.0])
            length = 0.4 * max(obj.box[2] - obj.box[0], obj.box[3] - obj.box[1])
            for k, rgb in enumerate(_AXIS_COLOURS):
                tip = origin + length * obj.rotation_optical[:2, k]
                cv2.line(canvas, tuple(int(round(c)) for c in origin), tuple(int(round(c)) for c in tip),
                         tuple(int(255 * c) for c in rgb), 2)
    return canvas


def debug_image_message(image: np.ndarray, frame: FrameResult, header):
    """sensor_msgs/Image rgb8 of ``draw_debug_image``."""
    return array_to_image(draw_debug_image(image, frame), "rgb8", header)
