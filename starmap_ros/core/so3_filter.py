"""Temporal filtering of one track's orientation on SO(3): confidence-weighted geodesic updates with jump gating.

Each accepted measurement M moves the state R along the geodesic toward it,
``R <- R @ so3_exp(k * so3_log(R^T @ M))`` with gain ``k = base_gain * confidence`` (an exponential moving average
on the rotation group; it does not depend on the frame the rotations are written in). A measurement further than
``gate_angle`` from the state is held back (the output stays) as a likely outlier such as a front/back flip; when
``jump_frames`` such measurements in a row agree with each other (each within ``gate_angle`` of the previous one),
the object really turned and the state jumps to the latest one. ``base_gain`` is ``FilterConfig.gain`` or, with
a time constant, ``1 - exp(-dt / time_constant_s)`` from the stamps, so the smoothing is the same at any rate.

Following motion: an exponential average lags a steady turn by (1 - k) / k of a frame's motion. With
``follow_angle`` set, the gain rises toward 1 with the innovation angle theta (state to measurement),
``k + (1 - k) * c * min(1, (theta / follow_angle)^2)`` (c: the confidence, k = base_gain * c): small
innovations (noise, a few degrees) are smoothed almost as before, large consistent ones (motion) are followed,
as adaptive low-pass filters for pointing devices do.

Constant turn rate: with ``velocity_gain`` set, the track also estimates its angular velocity omega (rad/s in
the state's own frame from the stamps, or rad per update without stamps). Each update first predicts
``R_pred = R @ so3_exp(omega * dt)`` (the predicted step capped at ``gate_angle``), gates and corrects around the
prediction, and moves omega by ``velocity_gain * c * so3_log(R_pred^T @ M) / dt`` (an alpha-beta filter on
SO(3)): a steady turn, or a camera moving round a still object, is then followed without the lag of the plain
average, and noise is still smoothed. Held-back measurements coast on the prediction; an accepted jump and
``reset`` clear omega.

Symmetric objects: an ``equivalents`` callable (rotation -> rotations equivalent under the object's symmetry)
lets the filter compare the state with the closest equivalent of each measurement; without one there is none.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from starmap_ros.core.geometry import rotation_error, so3_exp, so3_log

Equivalents = Callable[[np.ndarray], Sequence[np.ndarray]]


@dataclass(frozen=True)
class FilterConfig:
    """Settings of the SO(3) filter and of the tracker that owns one filter per track.

    gain: fraction of the way toward a confidence-1 measurement per update, in (0, 1] (1 = no smoothing);
    time_constant_s: if set (> 0 s), replaces ``gain`` by 1 - exp(-dt / time_constant_s) with dt from the stamps;
    gate_angle: radians, measurements further than this from the state are held back as outliers;
    follow_angle: radians or None (off); the innovation at which the gain reaches 1 (module docstring);
    velocity_gain: in [0, 1); the fraction of each innovation (per dt) added to the angular-velocity estimate
    (module docstring); 0 = no velocity (a plain average);
    jump_frames: consecutive held-back, mutually consistent measurements after which the jump is accepted (>= 1);
    track_timeout: seconds without a detection after which a track is dropped;
    min_iou: box overlap (intersection over union) needed to match a detection without id to a track, in (0, 1].
    """

    # gain 0.3, follow 30 deg (the gate), velocity gain 0.05: chosen for the 192 px model (lite0_192, less raw
    # noise than the first run's model the earlier 0.5 / 12 deg / 0.2 were chosen with) by make filter-grid
    # (training.filter_grid, tuning seeds 0-2; docs/reliability.md): jitter cut 5.4x (orbit) and 3.3x (turn) with
    # MedErr lower than unfiltered on both, against 2.9x / 2.6x for the earlier settings. Smoother settings (gain
    # 0.2, velocity 0.02, follow 45 deg) cut more there but raised the turn's MedErr 1.7 deg on a 3x faster
    # motion; these lowered it on every sequence.
    gain: float = 0.3
    time_constant_s: float | None = None
    gate_angle: float = math.radians(30.0)
    follow_angle: float | None = math.radians(30.0)
    velocity_gain: float = 0.05
    jump_frames: int = 3
    track_timeout: float = 1.0
    min_iou: float = 0.3

    def __post_init__(self) -> None:
        checks = [
            (math.isfinite(self.gain) and 0.0 < self.gain <= 1.0, "gain must be in (0, 1] (1 = no smoothing)"),
            (self.time_constant_s is None or (math.isfinite(self.time_constant_s) and self.time_constant_s > 0),
             "time_constant_s must be > 0 seconds or None (use gain)"),
            (math.isfinite(self.gate_angle) and 0.0 < self.gate_angle <= math.pi,
             "gate_angle must be in (0, pi] radians"),
            (self.follow_angle is None or (math.isfinite(self.follow_angle) and self.follow_angle > 0),
             "follow_angle must be > 0 radians or None (off)"),
            (math.isfinite(self.velocity_gain) and 0.0 <= self.velocity_gain < 1.0,
             "velocity_gain must be in [0, 1) (0 = no angular-velocity estimate)"),
            (int(self.jump_frames) == self.jump_frames and self.jump_frames >= 1,
             "jump_frames must be an integer >= 1"),
            (math.isfinite(self.track_timeout) and self.track_timeout > 0, "track_timeout must be > 0 seconds"),
            (math.isfinite(self.min_iou) and 0.0 < self.min_iou <= 1.0, "min_iou must be in (0, 1]"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"FilterConfig: {message}; got {self}")


def _as_rotation(rotation) -> np.ndarray:
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"OrientationFilter: a measurement must be a finite (3, 3) rotation, got shape {r.shape}")
    u, _, vt = np.linalg.svd(r)
    if np.linalg.det(u @ vt) < 0 or not np.allclose(u @ vt, r, atol=1e-6):
        raise ValueError("OrientationFilter: a measurement must be a proper rotation matrix (R^T R = I, det = +1)")
    return r


class OrientationFilter:
    """The filtered orientation of one track. Rotations (3, 3) in any fixed frame (the tracker uses the optical
    frame); confidence in [0, 1] (None = 1); stamps in nanoseconds (needed only with ``time_constant_s``)."""

    def __init__(self, config: FilterConfig | None = None, equivalents: Equivalents | None = None):
        self.config = config or FilterConfig()
        self.equivalents = equivalents
        self.rotation: np.ndarray | None = None
        self.angular_velocity = np.zeros(3)  # rad/s (rad per update without stamps), the state's own axes
        self.gated_frames = 0
        self._last_gated: np.ndarray | None = None
        self._last_stamp_ns: int | None = None

    def _closest_equivalent(self, measurement: np.ndarray) -> np.ndarray:
        if self.equivalents is None or self.rotation is None:
            return measurement
        candidates = [measurement, *[np.asarray(c, dtype=np.float64) for c in self.equivalents(measurement)]]
        return min(candidates, key=lambda c: rotation_error(self.rotation, c))

    def _base_gain(self, stamp_ns: int | None) -> float:
        tau = self.config.time_constant_s
        if tau is None:
            return self.config.gain
        if stamp_ns is None or self._last_stamp_ns is None:
            raise ValueError("OrientationFilter: time_constant_s needs a stamp (ns) with every measurement")
        return 1.0 - math.exp(-self._elapsed(stamp_ns) / tau)

    def _elapsed(self, stamp_ns: int | None) -> float:
        """Seconds since the previous update from the stamps, or 1 (one update) without them."""
        if stamp_ns is None or self._last_stamp_ns is None:
            return 1.0
        return max(int(stamp_ns) - self._last_stamp_ns, 0) * 1e-9

    def _predict(self, dt: float) -> None:
        """Advance the state by the angular velocity over dt (the step capped at the gate)."""
        turn = self.angular_velocity * dt
        angle = float(np.linalg.norm(turn))
        if angle > 0:
            self.rotation = self.rotation @ so3_exp(turn * min(1.0, self.config.gate_angle / angle))

    def update(self, rotation, confidence: float | None = 1.0, stamp_ns: int | None = None) -> np.ndarray:
        """Feed one measurement; returns the filtered rotation (3, 3) (a copy). The first one is taken as is."""
        measurement = _as_rotation(rotation)
        weight = 1.0 if confidence is None or not math.isfinite(confidence) else min(max(confidence, 0.0), 1.0)
        dt = self._elapsed(stamp_ns)
        if self.rotation is None:
            self.rotation = self._closest_equivalent(measurement).copy()
        else:
            self._predict(dt)
            self._correct(self._closest_equivalent(measurement), weight, dt, stamp_ns)
        if stamp_ns is not None:
            self._last_stamp_ns = int(stamp_ns)
        return self.rotation.copy()

    def _correct(self, measurement: np.ndarray, weight: float, dt: float, stamp_ns: int | None) -> None:
        innovation = rotation_error(self.rotation, measurement)
        if innovation > self.config.gate_angle:
            self._hold_back(measurement)
            return
        self.gated_frames, self._last_gated = 0, None
        step = self._base_gain(stamp_ns) * weight
        if self.config.follow_angle is not None:  # weighted too: a confidence-0 measurement never moves it
            step += (1.0 - step) * weight * min(1.0, (innovation / self.config.follow_angle) ** 2)
        error = so3_log(self.rotation.T @ measurement)
        if step > 0:
            self.rotation = self.rotation @ so3_exp(step * error)
        if self.config.velocity_gain > 0 and dt > 0:
            self.angular_velocity = self.angular_velocity + self.config.velocity_gain * weight * error / dt

    def _hold_back(self, measurement: np.ndarray) -> None:
        consistent = self._last_gated is None or rotation_error(self._last_gated, measurement) <= self.config.gate_angle
        self.gated_frames = self.gated_frames + 1 if consistent else 1
        self._last_gated = measurement
        if self.gated_frames >= self.config.jump_frames:
            self.rotation = measurement.copy()  # the jump persisted: the object really turned
            self.gated_frames, self._last_gated = 0, None
            self.angular_velocity = np.zeros(3)

    def reset(self) -> None:
        """Forget the state (the next measurement is taken as is)."""
        self.rotation, self.gated_frames, self._last_gated, self._last_stamp_ns = None, 0, None, None
        self.angular_velocity = np.zeros(3)
