"""The node's health figures and their /diagnostics message.

``NodeStats`` is plain Python (thread-safe; the executor's threads and the inference worker update it).
``snapshot`` returns the figures of the last reporting period and the totals; ``diagnostic_array`` turns a
snapshot into a diagnostic_msgs/DiagnosticArray. Rates are per second of wall time over the period; latency
is receive-to-publish time measured as (now - image header stamp), in milliseconds, so it includes transport
and queueing but is only meaningful when the publisher's clock is this host's. Frames lost inside DDS before
they reach the node cannot be seen or counted here.

Level: ERROR when an error happened during the period; WARN when images arrived but no frame was published,
or frames/boxes were dropped during the period; OK otherwise.

Nothing is lost without a count: every received image is published as a frame, dropped for one of
``IMAGE_DROP_REASONS``, or still pending (queued for a partner, waiting for or in inference), so
received_images_total = frames_total + those drops + pending_images (exact whenever the node is idle; a frame
being published may be counted in two places for an instant). The other drop reasons count boxes
("box_*"), detection sets ("sync_detections_*", "detections_*") or camera_info messages.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from starmap_ros.runtime import input_gate

INPUT_COUNTERS = ("images", "detections", "camera_info")
#: Drop reasons that each stand for one received image (see the module docstring): the worker's, then the
#: input gate's (stamp checks and pairing: the names the bag tools count too).
IMAGE_DROP_REASONS = ("frame_replaced", "bad_image", "bad_detections", "frame_failed",
                      *input_gate.IMAGE_DROP_REASONS)


@dataclass
class _Period:
    received: Counter = field(default_factory=Counter)
    drops: Counter = field(default_factory=Counter)
    frames: int = 0
    objects: int = 0
    estimates: int = 0
    latency_ms: list = field(default_factory=list)
    inference_ms: list = field(default_factory=list)
    errors: int = 0
    low_confidence: int = 0


def _mean(values) -> float:
    return float(sum(values) / len(values)) if values else 0.0


class NodeStats:
    """Counters and timings of the node. All methods are thread-safe."""

    def __init__(self, clock=time.monotonic):
        self._clock = clock
        self._lock = threading.Lock()
        self._period = _Period()
        self._period_start = clock()
        self._totals = _Period()
        self._last_error = ""
        self._last_error_age_start: float | None = None
        self._last_warning = ""

    def received(self, kind: str) -> None:
        """Count one incoming message of ``kind`` ("images", "detections", "camera_info")."""
        with self._lock:
            self._period.received[kind] += 1
            self._totals.received[kind] += 1

    def dropped(self, reason: str, count: int = 1) -> None:
        """Count ``count`` dropped frames / boxes / messages for ``reason``."""
        if count <= 0:
            return
        with self._lock:
            self._period.drops[reason] += count
            self._totals.drops[reason] += count

    def frame(self, objects: int, estimates: int, inference_ms: float, latency_ms: float,
              low_confidence: int = 0) -> None:
        """Record one published frame (low_confidence: its estimates hidden below min_confidence)."""
        with self._lock:
            for period in (self._period, self._totals):
                period.frames += 1
                period.objects += objects
                period.estimates += estimates
                period.low_confidence += low_confidence
            self._period.latency_ms.append(latency_ms)
            self._period.inference_ms.append(inference_ms)

    def error(self, message: str) -> None:
        """Record an error (bad message, failed frame); the latest one is reported."""
        with self._lock:
            self._period.errors += 1
            self._totals.errors += 1
            self._last_error = message
            self._last_error_age_start = self._clock()

    def warning(self, message: str) -> None:
        """Record a warning (a dropped message with a known cause); the latest one is reported."""
        with self._lock:
            self._last_warning = message

    def snapshot(self, reset: bool = True) -> dict:
        """Figures of the period since the last reset, plus totals. Keys: period_s, rates_hz (per input and
        "frames"), received (this period) and received_total (by input), drops (this period, by reason),
        drops_total, frames_total, objects_per_frame, estimates_per_frame, low_confidence (estimates hidden
        below min_confidence this period) and low_confidence_total, latency_ms_mean/max,
        inference_ms_mean/max, errors, errors_total, last_error, last_error_age_s (None when there was none),
        last_warning."""
        with self._lock:
            now = self._clock()
            period, elapsed = self._period, max(now - self._period_start, 1e-9)
            rates = {kind: period.received[kind] / elapsed for kind in INPUT_COUNTERS}
            rates["frames"] = period.frames / elapsed
            snap = {
                "period_s": elapsed, "rates_hz": rates, "received": dict(period.received),
                "received_total": dict(self._totals.received),
                "drops": dict(period.drops), "drops_total": dict(self._totals.drops),
                "frames": period.frames, "frames_total": self._totals.frames,
                "objects_per_frame": period.objects / period.frames if period.frames else 0.0,
                "estimates_per_frame": period.estimates / period.frames if period.frames else 0.0,
                "low_confidence": period.low_confidence, "low_confidence_total": self._totals.low_confidence,
                "latency_ms_mean": _mean(period.latency_ms),
                "latency_ms_max": max(period.latency_ms, default=0.0),
                "inference_ms_mean": _mean(period.inference_ms),
                "inference_ms_max": max(period.inference_ms, default=0.0),
                "errors": period.errors, "errors_total": self._totals.errors, "last_error": self._last_error,
                "last_error_age_s": None if self._last_error_age_start is None
                else now - self._last_error_age_start,
                "last_warning": self._last_warning,
            }
            if reset:
                self._period, self._period_start = _Period(), now
            return snap


def level_and_message(snap: dict) -> tuple[str, str]:
    """("OK" | "WARN" | "ERROR", summary) for a snapshot (the rule is in the module docstring)."""
    if snap["errors"]:
        return "ERROR", f"{snap['errors']} error(s); last: {snap['last_error']}"
    if snap["received"].get("images", 0) and not snap["frames"]:
        return "WARN", "images arrive but no frame was published (waiting for detections? see drops)"
    if sum(snap["drops"].values()):
        reasons = ", ".join(f"{k}={v}" for k, v in sorted(snap["drops"].items()))
        return "WARN", f"dropped: {reasons}"
    return "OK", f"{snap['rates_hz']['frames']:.1f} frames/s"


def _fmt(value) -> str:
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def key_values(snap: dict) -> list[tuple[str, str]]:
    """The snapshot as flat (key, value) strings, in a stable order. ``pending_images``,
    ``pending_detections`` (the node's queue lengths), ``confidence_model`` (the confidence JSON in use, or
    "none") and ``temporal_filter`` appear when the snapshot has them (the node adds them)."""
    pairs = [(f"rate_{kind}_hz", snap["rates_hz"][kind]) for kind in (*INPUT_COUNTERS, "frames")]
    received = snap.get("received_total", {})
    pairs += [(f"received_{kind}_total", received.get(kind, 0)) for kind in INPUT_COUNTERS]
    pairs += [(key, snap[key]) for key in ("pending_images", "pending_detections") if key in snap]
    pairs += [("frames_total", snap["frames_total"]), ("objects_per_frame", snap["objects_per_frame"]),
              ("estimates_per_frame", snap["estimates_per_frame"]),
              ("low_confidence_total", snap.get("low_confidence_total", 0)),
              ("latency_ms_mean", snap["latency_ms_mean"]),
              ("latency_ms_max", snap["latency_ms_max"]), ("inference_ms_mean", snap["inference_ms_mean"]),
              ("inference_ms_max", snap["inference_ms_max"])]
    pairs += [(key, snap[key]) for key in ("confidence_model", "temporal_filter") if key in snap]
    pairs += [(f"dropped_{reason}", count) for reason, count in sorted(snap["drops_total"].items())]
    pairs += [("errors_total", snap["errors_total"]), ("last_error", snap["last_error"] or "none"),
              ("last_warning", snap.get("last_warning") or "none"),
              ("transport_losses", "not visible to the node (frames lost inside DDS are not counted)")]
    return [(key, _fmt(value)) for key, value in pairs]


def diagnostic_array(snap: dict, stamp, name: str, hardware_id: str):
    """A diagnostic_msgs/DiagnosticArray with one DiagnosticStatus (level: the bytes constant)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    level, message = level_and_message(snap)
    status = DiagnosticStatus(level=getattr(DiagnosticStatus, level), name=name, message=message,
                              hardware_id=hardware_id,
                              values=[KeyValue(key=k, value=v) for k, v in key_values(snap)])
    array = DiagnosticArray(status=[status])
    array.header.stamp = stamp
    return array
