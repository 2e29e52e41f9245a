"""SO(3) exp/log and the per-track orientation filter: exactness, jitter, gating, jump acceptance, weighting."""

import math

import numpy as np
import pytest

from starmap_ros.core import geometry as g
from starmap_ros.core.so3_filter import FilterConfig, OrientationFilter


def random_rotation(rng):
    return g.matrix_from_quaternion(rng.normal(size=4))


def noisy(rotation, rng, sigma):
    return rotation @ g.so3_exp(rng.normal(0, sigma, 3))


def median_step(rotations):
    """Median angle (rad) between consecutive rotations."""
    return float(np.median([g.rotation_error(a, b) for a, b in zip(rotations[:-1], rotations[1:])]))


def test_so3_exp_log_round_trip_and_angle():
    rng = np.random.default_rng(0)
    for _ in range(200):
        r = random_rotation(rng)
        v = g.so3_log(r)
        np.testing.assert_allclose(g.so3_exp(v), r, atol=1e-9)
        assert np.linalg.norm(v) == pytest.approx(g.rotation_error(np.eye(3), r), abs=1e-9)
    for angle in (0.0, 1e-12, 1e-6, 0.5, np.pi - 1e-3, np.pi - 1e-6, np.pi):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        r = g.so3_exp(angle * axis)
        np.testing.assert_allclose(g.so3_exp(g.so3_log(r)), r, atol=1e-9)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(g.so3_exp([0, 0, np.pi / 2]), g.rot_z(np.pi / 2), atol=1e-15)
    np.testing.assert_allclose(g.so3_log(g.rot_x(0.3)), [0.3, 0, 0], atol=1e-15)
    with pytest.raises(ValueError, match="3-vector"):
        g.so3_exp([1.0, 2.0])


@pytest.mark.parametrize("bad", [dict(gain=0.0), dict(gain=1.5), dict(time_constant_s=0.0), dict(gate_angle=0.0),
                                 dict(gate_angle=4.0), dict(jump_frames=0), dict(jump_frames=2.5),
                                 dict(track_timeout=0.0), dict(min_iou=0.0), dict(gain=float("nan")),
                                 dict(follow_angle=0.0), dict(follow_angle=float("inf")), dict(velocity_gain=1.0),
                                 dict(velocity_gain=-0.1)])
def test_config_validation(bad):
    with pytest.raises(ValueError, match="FilterConfig"):
        FilterConfig(**bad)


def test_exact_on_constant_noise_free_input():
    truth = random_rotation(np.random.default_rng(1))
    f = OrientationFilter(FilterConfig(gain=0.3))
    for _ in range(50):
        out = f.update(truth, 0.8)
        np.testing.assert_array_equal(out, truth)


def test_reduces_jitter_of_noisy_input_at_least_twice():
    rng = np.random.default_rng(2)
    truth = random_rotation(rng)
    measurements = [noisy(truth, rng, math.radians(3.0)) for _ in range(300)]
    f = OrientationFilter(FilterConfig(gain=0.3))
    outputs = [f.update(m, 1.0) for m in measurements]
    raw, filtered = median_step(measurements[20:]), median_step(outputs[20:])
    assert filtered * 2 <= raw, (math.degrees(raw), math.degrees(filtered))
    raw_err = np.median([g.rotation_error(m, truth) for m in measurements[20:]])
    assert np.median([g.rotation_error(o, truth) for o in outputs[20:]]) < raw_err


def test_follows_a_real_ninety_degree_turn_within_jump_frames():
    rng = np.random.default_rng(3)
    before = random_rotation(rng)
    after = before @ g.rot_z(np.pi / 2)
    config = FilterConfig(gain=0.3, gate_angle=math.radians(30), jump_frames=4)
    f = OrientationFilter(config)
    for _ in range(10):
        f.update(before)
    outputs = [f.update(after) for _ in range(config.jump_frames)]
    for held in outputs[:-1]:  # gated: the old orientation is held
        assert g.rotation_error(held, before) < 1e-12
    assert g.rotation_error(outputs[-1], after) < 1e-12
    assert g.rotation_error(f.update(after), after) < 1e-12


def test_single_flips_and_inconsistent_outliers_are_rejected():
    rng = np.random.default_rng(4)
    truth = random_rotation(rng)
    f = OrientationFilter(FilterConfig(jump_frames=2))
    f.update(truth)
    flipped = truth @ g.rot_z(np.pi)
    assert g.rotation_error(f.update(flipped), truth) < 1e-12  # one flip: held back
    assert g.rotation_error(f.update(truth), truth) < 1e-12  # and forgotten
    for k in range(6):  # outliers that disagree with each other never add up to a jump
        outlier = truth @ (g.rot_x(np.pi / 2) if k % 2 else g.rot_z(-np.pi / 2))  # 120 deg apart
        assert g.rotation_error(f.update(outlier), truth) < 1e-12


def test_confidence_weights_the_step():
    start = np.eye(3)
    target = g.rot_z(0.2)
    for confidence, expected in [(1.0, 0.25 * 0.2), (0.5, 0.125 * 0.2), (0.0, 0.0), (None, 0.25 * 0.2)]:
        f = OrientationFilter(FilterConfig(gain=0.25, follow_angle=None))  # the fixed gain alone
        f.update(start)
        out = f.update(target, confidence)
        assert g.rotation_error(out, start) == pytest.approx(expected, abs=1e-12)
        assert g.rotation_error(out, start) + g.rotation_error(out, target) == pytest.approx(0.2, abs=1e-12)


def test_time_constant_gain_from_stamps():
    f = OrientationFilter(FilterConfig(time_constant_s=0.5, follow_angle=None))
    f.update(np.eye(3), stamp_ns=0)
    out = f.update(g.rot_x(0.1), stamp_ns=250_000_000)  # dt = 0.25 s
    assert g.rotation_error(out, np.eye(3)) == pytest.approx((1 - math.exp(-0.5)) * 0.1, abs=1e-12)
    with pytest.raises(ValueError, match="stamp"):
        f.update(np.eye(3))


def test_symmetry_hook_picks_the_closest_equivalent():
    truth = g.rot_x(0.4)
    f = OrientationFilter(FilterConfig(jump_frames=1), equivalents=lambda r: [r @ g.rot_z(np.pi)])
    f.update(truth)
    out = f.update(truth @ g.rot_z(np.pi))  # the same pose of a 2-fold symmetric object: no jump
    assert g.rotation_error(out, truth) < 1e-12


def test_rejects_bad_measurements():
    f = OrientationFilter()
    with pytest.raises(ValueError, match="finite"):
        f.update(np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="proper rotation"):
        f.update(np.diag([1.0, 1.0, -1.0]))
    f.update(np.eye(3))
    f.reset()
    assert f.rotation is None


def test_follow_angle_cuts_the_lag_of_a_steady_turn_and_still_smooths_noise():
    rng = np.random.default_rng(7)
    start, sigma = random_rotation(rng), math.radians(1.0)
    truth = [start @ g.rot_z(math.radians(4.0) * i) for i in range(40)]  # 4 deg per frame about the object's z
    noisy_in = [noisy(r, rng, sigma) for r in truth]
    fixed = OrientationFilter(FilterConfig(gain=0.5, follow_angle=None, velocity_gain=0.0))
    follow = OrientationFilter(FilterConfig(gain=0.5, follow_angle=math.radians(10.0), velocity_gain=0.0))
    lag = {name: np.median([g.rotation_error(f.update(m), t) for m, t in zip(noisy_in, truth)][10:])
           for name, f in (("fixed", fixed), ("follow", follow))}
    # the fixed gain lags a steady turn by (1 - k) / k frames of motion: 4 deg at k = 0.5
    assert math.degrees(lag["fixed"]) == pytest.approx(4.0, abs=1.0) and lag["follow"] < 0.6 * lag["fixed"]
    still = random_rotation(rng)
    inputs = [noisy(still, rng, sigma) for _ in range(60)]
    f = OrientationFilter(FilterConfig(gain=0.5, follow_angle=math.radians(10.0)))
    outputs = [f.update(m) for m in inputs]
    assert median_step(outputs) < median_step(inputs) / 2.0  # noise stays well below follow_angle: still smoothed


def test_velocity_gain_follows_a_steady_turn_without_lag_and_still_smooths_noise():
    """A steady 4 deg/frame turn (stamps at 10 Hz): the plain average (follow off) lags it by about 4 deg; with
    the angular-velocity estimate the lag disappears while still, noisy input is still smoothed at least 2x."""
    rng = np.random.default_rng(8)
    start, sigma = random_rotation(rng), math.radians(1.0)
    truth = [start @ g.rot_z(math.radians(4.0) * i) for i in range(60)]
    noisy_in = [noisy(r, rng, sigma) for r in truth]
    stamps = [i * 100_000_000 for i in range(60)]
    lag = {}
    for name, beta in (("plain", 0.0), ("velocity", 0.2)):
        f = OrientationFilter(FilterConfig(gain=0.5, follow_angle=None, velocity_gain=beta))
        lag[name] = np.median([g.rotation_error(f.update(m, stamp_ns=s), t)
                               for m, t, s in zip(noisy_in, truth, stamps)][20:])
    assert math.degrees(lag["plain"]) == pytest.approx(4.0, abs=1.0) and lag["velocity"] < 0.4 * lag["plain"]
    f = OrientationFilter(FilterConfig(gain=0.5, follow_angle=None, velocity_gain=0.2))
    last = None
    for m, s in zip(noisy_in, stamps):
        last = f.update(m, stamp_ns=s)
    rate = np.linalg.norm(f.angular_velocity)  # rad/s: 4 deg per 0.1 s
    assert math.degrees(rate) == pytest.approx(40.0, rel=0.15) and last is not None
    still = random_rotation(rng)
    inputs = [noisy(still, rng, sigma) for _ in range(60)]
    f = OrientationFilter(FilterConfig(gain=0.5, velocity_gain=0.2))
    outputs = [f.update(m, stamp_ns=i * 100_000_000) for i, m in enumerate(inputs)]
    assert median_step(outputs) < median_step(inputs) / 2.0
    f.reset()
    assert not np.any(f.angular_velocity)


def test_velocity_is_exact_on_a_constant_orientation_and_cleared_by_an_accepted_jump():
    truth = random_rotation(np.random.default_rng(9))
    f = OrientationFilter(FilterConfig(jump_frames=2, velocity_gain=0.3))
    for i in range(10):
        np.testing.assert_array_equal(f.update(truth, stamp_ns=i), truth)
    turned = truth @ g.rot_x(np.pi / 2)
    f.update(turned)
    out = f.update(turned)  # the second consistent held-back one: the jump is accepted
    assert g.rotation_error(out, turned) < 1e-12 and not np.any(f.angular_velocity)
