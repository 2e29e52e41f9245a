"""The input gate: which images and detection sets reach the pipeline, paired, and why the others did not.

The node and the bag tools (``bag/frames.py``: ``starmap-bag run`` and ``tune``) feed every image and
detection set, with its header stamp and the receiving clock's time, to one ``InputGate``:
1. stamp checks: a stamp of 0 ("zero_stamp") or more than ``max_future_s`` ahead of the clock
   ("future_stamp") is dropped on arrival: one such pair would make every later message stale;
2. pairing: a ``PairingStrategy`` pairs images with detection sets (``StampSynchronizer``: exact stamp
   first, then within the slop; see ``stamp_sync``); without one (whole-image mode) each admitted image
   passes alone;
3. jump reset: a stamp ``jump_limit_s(slop)`` (STAMP_JUMP_S, or twice the slop) or more behind the last
   paired one restarts the pairing (publisher restarted, bag looped) instead of being dropped as late;
4. drop accounting, one name per reason, as the node's /diagnostics reports them: "<stream>_zero_stamp",
   "<stream>_future_stamp" and "sync_<stream>_<what>" (what: overflow, unmatched, stale, reset), stream
   "image" or "detections". ``IMAGE_DROP_REASONS`` each stand for one image: every image given to the gate
   is released in a pair, dropped under one of them, or still pending (``pending``).

Clock: the node passes its ROS clock's time; the bag tools the message's bag receive time (what the
recorder's clock read on arrival). ``now_ns`` <= 0 (a sim clock that has not started, a bag without receive
times) skips the future check. Thread-safe: one lock around the checks and the pairing; callers handle the
returned pairs outside it. The pairing strategy is swappable (``InputGate(pairing)``): the bag tools' default
is ``InputGate.by_stamp_index`` (``StampIndexPairing``: every detection set of the bag indexed first, then
each image paired by exact stamp, else the nearest within the slop, whatever the log order).
"""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass
from typing import Protocol

from starmap_ros.runtime.stamp_sync import MatchedPair, StampIndexPairing, StampSynchronizer

__all__ = ["DROP_REASONS", "IMAGE_DROP_REASONS", "MAX_FUTURE_STAMP_S", "STAMP_JUMP_S", "STAMP_PROBLEMS", "Admission",
           "InputGate", "PairingStrategy", "jump_limit_s", "jump_message", "stamp_problem", "stamp_to_ns"]

MAX_FUTURE_STAMP_S = 10.0  # s; clocks of one robot agree far better, a larger lead is a broken stamp
STAMP_JUMP_S = 2.0  # s; a stamp this far behind the last paired one is a restart, not a late message
STAMP_PROBLEMS = ("zero_stamp", "future_stamp")
IMAGE_DROP_REASONS = ("image_zero_stamp", "image_future_stamp", "sync_image_overflow", "sync_image_unmatched",
                      "sync_image_stale", "sync_image_reset")
DETECTIONS_DROP_REASONS = tuple(reason.replace("image", "detections") for reason in IMAGE_DROP_REASONS)
DROP_REASONS = IMAGE_DROP_REASONS + DETECTIONS_DROP_REASONS
STAMP_ADVICE = {
    "zero_stamp": "its header stamp is 0 (the publisher does not stamp its messages): stamps pair images "
                  "with detections and date the outputs, so fill header.stamp in the driver",
    "future_stamp": "its header stamp is {ahead:.1f} s ahead of {clock} (limit {limit:g} s): synchronise the "
                    "clocks (e.g. chrony), or use sim time in every node",
}


def stamp_to_ns(stamp) -> int:
    """A builtin_interfaces/Time (rclpy or rosbags; ``sec`` and ``nanosec``) as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamp_problem(stamp_ns: int, now_ns: int, max_future_s: float) -> str | None:
    """"zero_stamp" for an unset stamp (0), "future_stamp" for one more than ``max_future_s`` seconds ahead of
    ``now_ns`` (not checked while ``now_ns`` <= 0: a simulated clock that has not started), else None."""
    if int(stamp_ns) == 0:
        return "zero_stamp"
    if now_ns > 0 and int(stamp_ns) - int(now_ns) > max_future_s * 1e9:
        return "future_stamp"
    return None


def jump_limit_s(slop_s: float) -> float:
    """Backward stamp jump (s) that restarts the pairing: STAMP_JUMP_S, or twice the slop when that is more
    (a message late by up to the slop is still an ordinary late message)."""
    return max(STAMP_JUMP_S, 2.0 * float(slop_s))


class PairingStrategy(Protocol):
    """How images meet their detection sets (``StampSynchronizer`` is one).

    ``add_image`` / ``add_detections`` queue an item and return the ``MatchedPair``s that became ready;
    ``counters`` gives counts by SYNC_DROP_REASONS (missing = 0) plus "matched"; ``pending`` is (queued
    images, queued detection sets); ``resets`` counts restarts after a jump back, ``last_jump_s`` the latest
    jump in seconds (a strategy that never restarts leaves both 0).
    """

    resets: int
    last_jump_s: float

    def add_image(self, stamp_ns: int, item) -> list[MatchedPair]: ...

    def add_detections(self, stamp_ns: int, item) -> list[MatchedPair]: ...

    def counters(self) -> dict[str, int]: ...

    def pending(self) -> tuple[int, int]: ...


@dataclass(frozen=True)
class Admission:
    """What the gate did with one arrival. pairs: the pairs it released (image, detections, image stamp in
    ns); dropped: the drop reason when the arrival itself was dropped (a stamp problem or "sync_*_stale"),
    else None; advice: what to fix, for stamp problems; jump_s: seconds the stamps jumped back when this
    arrival restarted the pairing, else None."""

    pairs: tuple[MatchedPair, ...] = ()
    dropped: str | None = None
    advice: str | None = None
    jump_s: float | None = None


class InputGate:
    """Stamp checks, pairing, jump reset and drop accounting in front of the pipeline (see the module doc).

    pairing: the PairingStrategy, or None for whole-image mode (no detections: each image passes alone).
    max_future_s: largest lead of a stamp over the clock, seconds. clock_name: the clock as the advice for a
    future stamp names it ("this node's clock", "the bag's receive time").
    """

    def __init__(self, pairing: PairingStrategy | None, max_future_s: float = MAX_FUTURE_STAMP_S,
                 clock_name: str = "this node's clock"):
        self.pairing = pairing
        self.max_future_s = float(max_future_s)
        self.clock_name = clock_name
        self._lock = threading.Lock()
        self._stamp_drops: Counter = Counter()
        self._released = 0

    @classmethod
    def by_stamp(cls, slop_s: float, queue_size: int, **kwargs) -> InputGate:
        """The node's gate: a ``StampSynchronizer`` (``sync_slop``, ``sync_queue_size``) that restarts after
        a jump of ``jump_limit_s(slop_s)``. kwargs go to ``InputGate``."""
        return cls(StampSynchronizer(slop_s, queue_size, reset_after_s=jump_limit_s(slop_s)), **kwargs)

    @classmethod
    def by_stamp_index(cls, slop_s: float, **kwargs) -> InputGate:
        """The offline gate: a ``StampIndexPairing`` (give it every detection set first, then the images).
        kwargs go to ``InputGate``."""
        return cls(StampIndexPairing(slop_s), **kwargs)

    @property
    def pairs_detections(self) -> bool:
        """False in whole-image mode."""
        return self.pairing is not None

    def add_image(self, stamp_ns: int, now_ns: int, item) -> Admission:
        """Check and pair an image stamped ``stamp_ns`` arriving at clock time ``now_ns`` (both ns)."""
        return self._admit("image", int(stamp_ns), int(now_ns), item)

    def add_detections(self, stamp_ns: int, now_ns: int, item) -> Admission:
        """Check and pair a detection set (ValueError in whole-image mode, which takes none)."""
        if self.pairing is None:
            raise ValueError("this input gate runs in whole-image mode (no pairing): it takes no detections")
        return self._admit("detections", int(stamp_ns), int(now_ns), item)

    def counts(self) -> dict[str, int]:
        """Totals: every DROP_REASONS name, "released" (pairs or whole images let through) and
        "stamp_jumps" (pairing restarts)."""
        with self._lock:
            counts = {reason: 0 for reason in DROP_REASONS}
            counts.update(self._stamp_drops)
            if self.pairing is not None:
                counts.update({f"sync_{k}": v for k, v in self.pairing.counters().items() if k != "matched"})
            counts["released"] = self._released
            counts["stamp_jumps"] = self.pairing.resets if self.pairing is not None else 0
            return counts

    def pending(self) -> tuple[int, int]:
        """(images, detection sets) waiting for a partner."""
        return self.pairing.pending() if self.pairing is not None else (0, 0)

    def _admit(self, stream: str, stamp_ns: int, now_ns: int, item) -> Admission:
        problem = stamp_problem(stamp_ns, now_ns, self.max_future_s)
        with self._lock:
            if problem is not None:
                reason = f"{stream}_{problem}"
                self._stamp_drops[reason] += 1
                advice = STAMP_ADVICE[problem].format(ahead=(stamp_ns - now_ns) / 1e9, clock=self.clock_name,
                                                      limit=self.max_future_s)
                return Admission(dropped=reason, advice=advice)
            if self.pairing is None:
                self._released += 1
                return Admission(pairs=(MatchedPair(item, None, stamp_ns),))
            stale_key = f"{stream}_stale"
            stale, resets = self.pairing.counters().get(stale_key, 0), self.pairing.resets
            add = self.pairing.add_image if stream == "image" else self.pairing.add_detections
            pairs = tuple(add(stamp_ns, item))
            self._released += len(pairs)
            dropped = f"sync_{stale_key}" if self.pairing.counters().get(stale_key, 0) > stale else None
            jump_s = self.pairing.last_jump_s if self.pairing.resets != resets else None
            return Admission(pairs, dropped, None, jump_s)


def jump_message(jump_s: float) -> str:
    """The warning for a pairing restart after stamps jumped back by ``jump_s`` seconds."""
    return (f"stamps jumped back by {jump_s:.1f} s (publisher restarted or bag looped): pairing restarted, "
            "queued messages dropped")
