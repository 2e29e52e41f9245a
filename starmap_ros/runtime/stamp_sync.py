"""Pairing images with their detections by header stamp: the pairing engine of the input gate (no ROS).

``StampSynchronizer`` replaces message_filters (not installable here). Stamps are integer nanoseconds.
Policy, deterministic for a given arrival order:
- queued images are served oldest first; for each, a detection set with the same stamp matches at once
  (exact match first);
- otherwise an image and a detection set within ``slop_s`` of each other match as soon as each is the
  other's nearest queued counterpart (a closer one arriving later is not waited for; ties go to the
  earlier stamp);
- after a match, queued images and detection sets at or before the matched stamps can never match any
  more and are dropped ("image_unmatched", "detections_unmatched"); later arrivals at or before them are
  dropped on arrival ("image_stale", "detections_stale");
- each queue holds at most ``queue_size`` entries; beyond that the oldest stamp goes
  ("image_overflow", "detections_overflow");
- with ``reset_after_s``, an arrival that far or farther behind the last matched stamp of its stream is a
  jump back (publisher restarted, bag looped), not a late message: the pairing restarts (queued entries are
  dropped as "image_reset" / "detections_reset", ``resets`` counts it) and the arrival is queued.
The lock is held only for these queue operations; callers process the returned pairs outside it.
``input_gate.InputGate`` puts the stamp checks in front of it and names its counters as the node reports them.
"""

from __future__ import annotations

import bisect
import math
import threading
from dataclasses import dataclass

SYNC_DROP_REASONS = ("image_overflow", "detections_overflow", "image_unmatched", "detections_unmatched",
                     "image_stale", "detections_stale", "image_reset", "detections_reset")


@dataclass(frozen=True)
class MatchedPair:
    """An image and its detections; ``stamp_ns`` is the image's stamp."""

    image: object
    detections: object
    stamp_ns: int

    def __iter__(self):
        # lets callers unpack ``image, detections, stamp = pair``
        return iter((self.image, self.detections, self.stamp_ns))


class _StampQueue:
    """Entries (stamp_ns, sequence, item) by stamp; the sequence keeps equal stamps in arrival order."""

    def __init__(self):
        self.entries: list[tuple[int, int, object]] = []
        self._sequence = 0

    def insert(self, stamp_ns: int, item) -> None:
        self._sequence += 1
        bisect.insort(self.entries, (stamp_ns, self._sequence, item), key=lambda e: (e[0], e[1]))

    def drop_oldest(self) -> None:
        self.entries.pop(0)

    def drop_up_to(self, stamp_ns: int) -> int:
        """Remove the entries with stamp <= stamp_ns; returns how many."""
        keep = bisect.bisect_right(self.entries, stamp_ns, key=lambda e: e[0])
        del self.entries[:keep]
        return keep

    def nearest(self, stamp_ns: int) -> int | None:
        """Index of the entry nearest ``stamp_ns`` (the earlier one on a tie), or None when empty."""
        if not self.entries:
            return None
        pos = bisect.bisect_left(self.entries, stamp_ns, key=lambda e: e[0])
        candidates = [i for i in (pos - 1, pos) if 0 <= i < len(self.entries)]
        return min(candidates, key=lambda i: (abs(self.entries[i][0] - stamp_ns), i))


class StampSynchronizer:
    """Thread-safe pairing of images and detection sets by stamp (see the module docstring for the policy).

    slop_s: largest stamp difference in seconds for an approximate match (0 = exact only).
    queue_size: entries kept per stream while waiting for a counterpart (>= 1).
    reset_after_s: backward jump in seconds that restarts the pairing (None = never; see the module doc).
    """

    def __init__(self, slop_s: float, queue_size: int, reset_after_s: float | None = None):
        if not (math.isfinite(slop_s) and slop_s >= 0):
            raise ValueError(f"slop_s must be a finite number of seconds >= 0, got {slop_s}")
        if int(queue_size) < 1 or int(queue_size) != queue_size:
            raise ValueError(f"queue_size must be an integer >= 1, got {queue_size}")
        if reset_after_s is not None and not (math.isfinite(reset_after_s) and reset_after_s > 0):
            raise ValueError(f"reset_after_s must be a finite number of seconds > 0 or None (never), got "
                             f"{reset_after_s}")
        self.reset_ns = None if reset_after_s is None else int(round(reset_after_s * 1e9))
        self.resets = 0
        self.last_jump_s = 0.0
        self.slop_ns = int(round(slop_s * 1e9))
        self.queue_size = int(queue_size)
        self._lock = threading.Lock()
        self._images = _StampQueue()
        self._detections = _StampQueue()
        self._last_image_ns: int | None = None
        self._last_detections_ns: int | None = None
        self._counters = {reason: 0 for reason in SYNC_DROP_REASONS}
        self._counters["matched"] = 0

    def add_image(self, stamp_ns: int, item) -> list[MatchedPair]:
        """Queue an image; returns the pairs that became ready (usually zero or one)."""
        return self._add(int(stamp_ns), item, is_image=True)

    def add_detections(self, stamp_ns: int, item) -> list[MatchedPair]:
        """Queue a detection set; returns the pairs that became ready (usually zero or one)."""
        return self._add(int(stamp_ns), item, is_image=False)

    def counters(self) -> dict[str, int]:
        """A snapshot of the drop counters by reason, plus "matched"."""
        with self._lock:
            return dict(self._counters)

    def pending(self) -> tuple[int, int]:
        """(queued images, queued detection sets)."""
        with self._lock:
            return len(self._images.entries), len(self._detections.entries)

    def reset(self) -> None:
        """Drop queued entries (counted as "image_reset" / "detections_reset") and forget the last matched
        stamps (e.g. after a bag loop or clock jump)."""
        with self._lock:
            self._reset_locked()

    def _reset_locked(self) -> None:
        self._counters["image_reset"] += len(self._images.entries)
        self._counters["detections_reset"] += len(self._detections.entries)
        self._images, self._detections = _StampQueue(), _StampQueue()
        self._last_image_ns = self._last_detections_ns = None

    def _add(self, stamp_ns: int, item, is_image: bool) -> list[MatchedPair]:
        kind = "image" if is_image else "detections"
        with self._lock:
            queue = self._images if is_image else self._detections
            last = self._last_image_ns if is_image else self._last_detections_ns
            if last is not None and stamp_ns <= last:
                if self.reset_ns is None or last - stamp_ns < self.reset_ns:
                    self._counters[f"{kind}_stale"] += 1
                    return []
                self._reset_locked()
                self.resets += 1
                self.last_jump_s = (last - stamp_ns) / 1e9
                queue = self._images if is_image else self._detections
            queue.insert(stamp_ns, item)
            if len(queue.entries) > self.queue_size:
                queue.drop_oldest()
                self._counters[f"{kind}_overflow"] += 1
            return self._release_matches()

    def _release_matches(self) -> list[MatchedPair]:
        pairs = []
        while True:
            match = self._find_match()
            if match is None:
                return pairs
            i, j = match
            image_ns, _, image = self._images.entries.pop(i)
            detections_ns, _, detections = self._detections.entries.pop(j)
            pairs.append(MatchedPair(image, detections, image_ns))
            self._counters["matched"] += 1
            self._last_image_ns, self._last_detections_ns = image_ns, detections_ns
            self._counters["image_unmatched"] += self._images.drop_up_to(image_ns)
            self._counters["detections_unmatched"] += self._detections.drop_up_to(detections_ns)

    def _find_match(self) -> tuple[int, int] | None:
        """(image index, detections index) of the oldest image that can match now, or None.

        Per image an equal stamp wins; otherwise the nearest detection set within slop, provided the image
        is that set's nearest image too.
        """
        detections = self._detections
        if not detections.entries:
            return None
        exact = {}
        for j, (stamp, _, _) in enumerate(detections.entries):
            exact.setdefault(stamp, j)
        for i, (stamp, _, _) in enumerate(self._images.entries):
            if stamp in exact:
                return i, exact[stamp]
            if self.slop_ns == 0:
                continue
            j = detections.nearest(stamp)
            det_stamp = detections.entries[j][0]
            if abs(det_stamp - stamp) <= self.slop_ns and self._images.nearest(det_stamp) == i:
                return i, j
        return None


class StampIndexPairing:
    """Offline pairing over a whole recording (``starmap-bag run`` / ``tune`` by default): every detection set
    is indexed first (``add_detections``, in any order), then each image (``add_image``) pairs at once with
    the detection set of exactly its stamp, else the nearest one within ``slop_s`` (the earlier on a tie),
    whatever the log order of the two; an image with neither is dropped as "image_unmatched".

    Unlike ``StampSynchronizer`` nothing waits, goes stale or overflows, and a detection set may serve more
    than one image (several images with its stamp, or within the slop). Detection sets that no image used,
    and later sets with an already indexed stamp, count as "detections_unmatched" (``counters``). A
    ``PairingStrategy`` for ``input_gate.InputGate``; it never restarts (``resets`` stays 0).
    """

    def __init__(self, slop_s: float):
        if not (math.isfinite(slop_s) and slop_s >= 0):
            raise ValueError(f"slop_s must be a finite number of seconds >= 0, got {slop_s}")
        self.slop_ns = int(round(slop_s * 1e9))
        self.resets = 0
        self.last_jump_s = 0.0
        self._lock = threading.Lock()
        self._index: dict[int, object] = {}
        self._stamps: list[int] = []
        self._used: set[int] = set()
        self._duplicates = 0
        self._counters = {reason: 0 for reason in SYNC_DROP_REASONS}
        self._counters["matched"] = 0

    def add_detections(self, stamp_ns: int, item) -> list[MatchedPair]:
        """Index a detection set (the first one of a stamp wins); pairs nothing by itself."""
        with self._lock:
            stamp = int(stamp_ns)
            if stamp in self._index:
                self._duplicates += 1
                return []
            self._index[stamp] = item
            bisect.insort(self._stamps, stamp)
            return []

    def add_image(self, stamp_ns: int, item) -> list[MatchedPair]:
        """The image's pair (exact stamp, else nearest within the slop), or [] (counted "image_unmatched")."""
        with self._lock:
            stamp = self._partner(int(stamp_ns))
            if stamp is None:
                self._counters["image_unmatched"] += 1
                return []
            self._used.add(stamp)
            self._counters["matched"] += 1
            return [MatchedPair(item, self._index[stamp], int(stamp_ns))]

    def _partner(self, stamp_ns: int) -> int | None:
        if stamp_ns in self._index:
            return stamp_ns
        pos = bisect.bisect_left(self._stamps, stamp_ns)
        near = [self._stamps[i] for i in (pos - 1, pos) if 0 <= i < len(self._stamps)]
        near = [s for s in near if abs(s - stamp_ns) <= self.slop_ns]
        return min(near, key=lambda s: (abs(s - stamp_ns), s)) if near else None

    def counters(self) -> dict[str, int]:
        """Drop counters by reason plus "matched" (detections_unmatched: sets no image has used so far)."""
        with self._lock:
            counters = dict(self._counters)
            counters["detections_unmatched"] = len(self._index) - len(self._used) + self._duplicates
            return counters

    def pending(self) -> tuple[int, int]:
        """(0, 0): images are answered at once and the index is not a queue."""
        return 0, 0
