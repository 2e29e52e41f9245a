"""Tracks across frames, one ``OrientationFilter`` each: matching by detection id, else by box overlap.

Per frame the tracker gets every object's box (x_min, y_min, x_max, y_max, image px), its rotation (3, 3) or
None (no estimate), its confidence and, when the detector gives one, its detection id and class. An object with
a non-empty id continues the track of that id (a class change under the same id starts a new track; an id
repeated within a frame counts once); the others are matched greedily by box IoU (highest first, at least
``FilterConfig.min_iou``, same class) to the id-less tracks. Unmatched objects start tracks. A track not seen
for more than ``track_timeout`` seconds is dropped; a stamp earlier than the previous frame's (a replayed bag)
clears all tracks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from starmap_ros.core.so3_filter import Equivalents, FilterConfig, OrientationFilter


def box_iou(boxes_a, boxes_b) -> np.ndarray:
    """Intersection over union (N, M) of boxes (N, 4) and (M, 4), (x_min, y_min, x_max, y_max) image px."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    width = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    height = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = width * height
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


@dataclass
class Track:
    """One tracked object: track_id (unique in the tracker), detection_id ("" = matched by overlap), class_id,
    last box (4,) image px, last stamp (ns) with a detection, and its orientation filter."""

    track_id: int
    detection_id: str
    class_id: str
    box: np.ndarray
    last_seen_ns: int
    filter: OrientationFilter


@dataclass(frozen=True)
class TrackedObject:
    """Per input object: its track id and the filtered rotation (3, 3), None when the object has no estimate
    this frame (the track lives on; its state is ``ObjectTracker.tracks[track_id].filter.rotation``);
    new_track is True for the track's first frame."""

    track_id: int
    rotation: np.ndarray | None
    new_track: bool


def _ids_or_blank(values, n: int, name: str) -> list[str]:
    if values is None:
        return [""] * n
    out = ["" if v is None else str(v) for v in values]
    if len(out) != n:
        raise ValueError(f"ObjectTracker.update: {n} boxes but {len(out)} {name}")
    return out


class ObjectTracker:
    """Keeps tracks and their filtered orientations; ``update`` once per frame, objects in detection order."""

    def __init__(self, config: FilterConfig | None = None, equivalents: Equivalents | None = None,
                 first_track_id: int = 0):
        self.config = config or FilterConfig()
        self.equivalents = equivalents  # symmetry hook, passed to every track's filter
        self.tracks: dict[int, Track] = {}
        self._next_id = int(first_track_id)  # a replacement tracker continues the ids (no id is reused)
        self._last_stamp_ns: int | None = None

    @property
    def next_track_id(self) -> int:
        """The id the next new track gets."""
        return self._next_id

    def reset(self) -> None:
        self.tracks.clear()
        self._last_stamp_ns = None

    def _expire(self, stamp_ns: int) -> None:
        if self._last_stamp_ns is not None and stamp_ns < self._last_stamp_ns:
            self.tracks.clear()  # time went backwards (a bag started again): nothing carries over
        timeout_ns = self.config.track_timeout * 1e9
        for track_id in [t.track_id for t in self.tracks.values() if stamp_ns - t.last_seen_ns > timeout_ns]:
            del self.tracks[track_id]
        self._last_stamp_ns = stamp_ns

    def _match(self, boxes: np.ndarray, ids: list[str], classes: list[str]) -> list[int | None]:
        """Track id per object (None = start a new track): by id first, then greedy IoU among id-less ones."""
        by_id = {(t.detection_id, t.class_id): t.track_id for t in self.tracks.values() if t.detection_id}
        matched: list[int | None] = [by_id.get((ids[i], classes[i])) if ids[i] else None for i in range(len(ids))]
        free_objects = [i for i in range(len(ids)) if not ids[i]]
        free_tracks = [t for t in self.tracks.values() if not t.detection_id]
        if free_objects and free_tracks:
            iou = box_iou(boxes[free_objects], np.array([t.box for t in free_tracks]))
            pairs = sorted(((iou[a, b], a, b) for a in range(len(free_objects)) for b in range(len(free_tracks))
                            if iou[a, b] >= self.config.min_iou
                            and classes[free_objects[a]] == free_tracks[b].class_id), reverse=True)
            used_objects, used_tracks = set(), set()
            for _, a, b in pairs:
                if a not in used_objects and b not in used_tracks:
                    matched[free_objects[a]] = free_tracks[b].track_id
                    used_objects.add(a)
                    used_tracks.add(b)
        return matched

    def update(self, stamp_ns: int, boxes, rotations: Sequence[np.ndarray | None],
               confidences: Sequence[float | None] | None = None, detection_ids: Sequence[str | None] | None = None,
               class_ids: Sequence[str] | None = None) -> list[TrackedObject]:
        """One frame: boxes (N, 4) image px, rotations N x ((3, 3) or None), confidences N in [0, 1] (None = 1),
        detection_ids N ("" / None = none), class_ids N. Returns one ``TrackedObject`` per object, in order."""
        xyxy = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        n = xyxy.shape[0]
        if len(rotations) != n:
            raise ValueError(f"ObjectTracker.update: {n} boxes but {len(rotations)} rotations")
        if not np.all(np.isfinite(xyxy)):
            raise ValueError("ObjectTracker.update: boxes must be finite (drop rejected boxes first)")
        conf = [1.0] * n if confidences is None else list(confidences)
        if len(conf) != n:
            raise ValueError(f"ObjectTracker.update: {n} boxes but {len(conf)} confidences")
        ids = _ids_or_blank(detection_ids, n, "detection_ids")
        ids = [d if d and d not in ids[:i] else "" for i, d in enumerate(ids)]  # a repeated id: match by overlap
        classes = _ids_or_blank(class_ids, n, "class_ids")
        stamp = int(stamp_ns)
        self._expire(stamp)
        matched = self._match(xyxy, ids, classes)
        results = []
        for i in range(n):
            new = matched[i] is None
            track = self._new_track(ids[i], classes[i], xyxy[i], stamp) if new else self.tracks[matched[i]]
            track.box, track.last_seen_ns = xyxy[i].copy(), stamp
            rotation = None if rotations[i] is None else track.filter.update(rotations[i], conf[i], stamp)
            results.append(TrackedObject(track.track_id, rotation, new))
        return results

    def _new_track(self, detection_id: str, class_id: str, box: np.ndarray, stamp_ns: int) -> Track:
        track = Track(self._next_id, detection_id, class_id, box.copy(), stamp_ns,
                      OrientationFilter(self.config, self.equivalents))
        self.tracks[track.track_id] = track
        self._next_id += 1
        return track
