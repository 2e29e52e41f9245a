"""numpy structured arrays <-> sensor_msgs/PointCloud2 record arrays (no sensor_msgs_py needed).

A PointCloud2 here is a table: one point per record, each field a named column at a byte offset in the
point. ``KEYPOINT_DTYPE`` is the node's ``~/keypoints`` layout and ``BOX_TABLE_DTYPE`` the box-table input
layout of DESIGN.md. Both directions honour ``point_step``, ``row_step``, field offsets, ``count`` and
``is_bigendian``; clouds are written little-endian as "unordered" (height 1) unless the array is 2-D.
Works with rclpy message classes (default) and rosbags message classes (``msg_type`` / ``field_type``).
"""

from __future__ import annotations

import numpy as np

from starmap_ros.ros.image_codec import as_uint8_buffer, build_message, is_rosbags_type, message_bytes

#: One point per keypoint: object index in the frame's detection order, template keypoint id (-1 = none),
#: image pixel position (u = column, v = row), peak score, depth channel (crop-side units, toward the camera),
#: the canonical-frame (CanView) location, and x, y, z: the keypoint on its pixel ray at the object's depth in
#: the optical frame (metres with metric depth, else at unit depth), so RViz can show the cloud. x, y, z come
#: last so that readers of the first nine fields by offset keep working.
KEYPOINT_DTYPE = np.dtype([
    ("object_index", "<i4"), ("keypoint_id", "<i4"), ("u", "<f4"), ("v", "<f4"), ("score", "<f4"),
    ("depth", "<f4"), ("canview_x", "<f4"), ("canview_y", "<f4"), ("canview_z", "<f4"),
    ("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
])

#: One point per detection box, corners in image pixels, header = the image's.
BOX_TABLE_DTYPE = np.dtype([
    ("x_min", "<f4"), ("y_min", "<f4"), ("x_max", "<f4"), ("y_max", "<f4"), ("score", "<f4"),
    ("class_id", "<i4"),
])

# sensor_msgs/PointField datatype constants (same values in rclpy and rosbags).
_DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_CODES = {np.dtype(v).str[1:]: k for k, v in _DATATYPES.items()}


class PointCloudError(ValueError):
    """A PointCloud2 or structured array that cannot be converted; the text names the field and the fix."""


def _field_list(dtype: np.dtype) -> list[tuple[str, int, int, int]]:
    """(name, offset, datatype code, count) for each field of a flat structured dtype."""
    if dtype.names is None:
        raise PointCloudError(f"expected a structured array (named fields), got dtype {dtype}")
    fields = []
    for name in dtype.names:
        sub, offset = dtype.fields[name][:2]
        base, shape = sub.base, sub.shape
        if len(shape) > 1 or base.names is not None:
            raise PointCloudError(
                f"field '{name}' ({sub}) is nested; only scalars and 1-D counts fit PointCloud2")
        code = _CODES.get(base.str[1:])
        if code is None:
            raise PointCloudError(
                f"field '{name}' has dtype {base}, which PointCloud2 cannot carry; use one of "
                "int8/uint8/int16/uint16/int32/uint32/float32/float64")
        fields.append((name, int(offset), code, int(shape[0]) if shape else 1))
    return fields


def _little_endian(dtype: np.dtype) -> np.dtype:
    """The same layout (names, offsets, itemsize) with every field little-endian."""
    formats = []
    for name in dtype.names:
        sub = dtype.fields[name][0]
        base = sub.base.newbyteorder("<")
        formats.append(np.dtype((base, sub.shape)) if sub.shape else base)
    return np.dtype({"names": list(dtype.names), "formats": formats,
                     "offsets": [dtype.fields[n][1] for n in dtype.names], "itemsize": dtype.itemsize})


def _little_endian_copy(arr: np.ndarray) -> np.ndarray:
    """``arr`` as a C-contiguous little-endian array; padding bytes zeroed when a copy is needed."""
    target = _little_endian(arr.dtype)
    if target == arr.dtype and arr.flags.c_contiguous:
        return arr
    out = np.zeros(arr.shape, dtype=target)
    for name in arr.dtype.names:
        out[name] = arr[name]
    return out


def structured_to_pointcloud2(points: np.ndarray, header, msg_type=None, field_type=None):
    """Build a PointCloud2 from a structured array: (N,) -> height 1 (unordered), (H, W) -> organised.

    Field offsets and point_step come from the array's dtype (padding kept); data is written little-endian.
    ``is_dense`` is True when no float field holds NaN or inf. An empty (0,) array gives width 0 and keeps
    the fields. ``msg_type`` / ``field_type`` are the PointCloud2 / PointField classes (default rclpy's
    sensor_msgs.msg, imported lazily; for rosbags pass both from the typestore).
    """
    arr = np.asarray(points)
    fields = _field_list(arr.dtype)
    if arr.ndim not in (1, 2):
        raise PointCloudError(f"points must be 1-D (N,) or 2-D (H, W), got shape {arr.shape}")
    height, width = (1, arr.shape[0]) if arr.ndim == 1 else arr.shape
    if msg_type is None:
        from sensor_msgs.msg import PointCloud2 as msg_type
    if field_type is None:
        if is_rosbags_type(msg_type):
            raise PointCloudError("a rosbags PointCloud2 class needs field_type= from the same typestore")
        from sensor_msgs.msg import PointField as field_type
    little = _little_endian_copy(arr)
    dense = all(bool(np.isfinite(little[name]).all()) for name, _, code, _ in fields if code in (7, 8))
    msg_fields = [field_type(name=name, offset=offset, datatype=code, count=count)
                  for name, offset, code, count in fields]
    point_step = arr.dtype.itemsize
    return build_message(msg_type, message_bytes(little.view(np.uint8), msg_type), header=header,
                         height=int(height), width=int(width), fields=msg_fields, is_bigendian=False,
                         point_step=point_step, row_step=point_step * int(width), is_dense=dense)


def pointcloud2_dtype(msg) -> np.dtype:
    """The structured dtype of one point of a PointCloud2 (offsets, counts, byte order and point_step)."""
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for field in msg.fields:
        code = int(field.datatype)
        if code not in _DATATYPES:
            raise PointCloudError(
                f"PointCloud2 field '{field.name}' has unknown datatype {code} (valid: 1-8)")
        if field.name in names:
            raise PointCloudError(f"PointCloud2 has two fields named '{field.name}'")
        count = int(field.count)
        base = np.dtype(order + _DATATYPES[code])
        # count 0 appears in some publishers' clouds and means one value in practice.
        formats.append(base if count <= 1 else np.dtype((base, (count,))))
        names.append(field.name)
        offsets.append(int(field.offset))
    point_step = int(msg.point_step)
    for name, fmt, offset in zip(names, formats, offsets):
        if offset < 0 or offset + fmt.itemsize > point_step:
            raise PointCloudError(
                f"PointCloud2 field '{name}' at offset {offset} ({fmt.itemsize} bytes) does not fit in "
                f"point_step={point_step}: fix the field offsets or point_step")
    try:
        return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    except ValueError as exc:
        raise PointCloudError(f"PointCloud2 fields overlap or are invalid: {exc}") from exc


def pointcloud2_to_structured(msg) -> np.ndarray:
    """The points of a PointCloud2 as a read-only structured array: (W,) for height 1, else (H, W).

    No copy is made: row padding (row_step > width * point_step) is skipped with strides. Fields keep the
    message's byte order, so values read correctly either way. Raises PointCloudError when data is shorter
    than height * row_step or the steps and offsets disagree.
    """
    for name in ("height", "width", "fields", "point_step", "row_step", "data", "is_bigendian"):
        if not hasattr(msg, name):
            raise PointCloudError(
                f"expected a sensor_msgs/PointCloud2, got {type(msg).__name__} without '{name}'")
    dtype = pointcloud2_dtype(msg)
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    if height < 0 or width < 0:
        raise PointCloudError(f"PointCloud2 has height={height}, width={width}: both must be >= 0")
    flat = as_uint8_buffer(msg.data, "PointCloud2 data", PointCloudError)
    if height * width == 0:
        out = np.zeros((width,) if height <= 1 else (height, width), dtype=dtype)
        out.flags.writeable = False
        return out
    if point_step <= 0:
        raise PointCloudError(f"PointCloud2 point_step={point_step} must be positive")
    if row_step < width * point_step:
        raise PointCloudError(
            f"PointCloud2 row_step={row_step} is shorter than width*point_step={width * point_step}: "
            "row_step is the row length in bytes")
    needed = height * row_step
    if flat.size < needed:
        raise PointCloudError(
            f"PointCloud2 data has {flat.size} bytes, but height*row_step = {height}*{row_step} = {needed} "
            "are needed: the message is truncated or its width/height/row_step are wrong")
    view = np.ndarray(shape=(height, width), dtype=dtype, buffer=flat[:needed],
                      strides=(row_step, point_step))
    view.flags.writeable = False
    return view[0] if height == 1 else view


def require_fields(points: np.ndarray, names, what: str) -> None:
    """Raise PointCloudError naming the missing columns when ``points`` lacks any of ``names``."""
    present = set(points.dtype.names or ())
    missing = [n for n in names if n not in present]
    if missing:
        raise PointCloudError(
            f"{what} lacks the field(s) {missing}; it has {sorted(present)} (expected {list(names)})")
