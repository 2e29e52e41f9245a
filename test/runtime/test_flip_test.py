"""The flip test: the crop's output averaged with the mirrored crop's, mirrored back, canview x negated."""

from __future__ import annotations

import numpy as np

from starmap_ros.runtime.flip_test import FlipTestRunner, mirror_output, with_flip_test
from starmap_ros.runtime.model_spec import ModelSpec
from starmap_ros.runtime.session import StarMapSession
from test.runtime.tiny_model import build_tiny_model

DOMAIN_ID = 98  # the node test below; no traffic leaves loopback


class _BlockMeanRunner:
    """Output = every channel the 4 x 4 block mean of input channel 0: it commutes with a mirror."""

    spec = ModelSpec(8, 2)

    def run(self, batch: np.ndarray) -> np.ndarray:
        pooled = batch[:, 0].reshape(len(batch), 2, 4, 2, 4).mean(axis=(2, 4))
        return np.repeat(pooled[:, None], 5, axis=1)


class _LeftColumnRunner:
    """Output = the input's leftmost column value on every cell (it does not commute with a mirror)."""

    spec = ModelSpec(8, 2)
    input_size = 8

    def __init__(self):
        self.calls = 0

    def run(self, batch: np.ndarray) -> np.ndarray:
        self.calls += 1
        left = batch[:, 0, 0, 0]
        return np.broadcast_to(left[:, None, None, None], (len(batch), 5, 2, 2)).astype(np.float32)


def test_flip_test_averages_with_the_mirrored_crop():
    batch = np.arange(2 * 3 * 8 * 8, dtype=np.float32).reshape(2, 3, 8, 8)
    plain = _BlockMeanRunner().run(batch)
    flipped = FlipTestRunner(_BlockMeanRunner()).run(batch)
    # Mirroring commutes with the block mean, so every channel but canview x is unchanged; canview x is
    # negated in the mirrored pass, so the average is zero.
    np.testing.assert_allclose(flipped[:, [0, 2, 3, 4]], plain[:, [0, 2, 3, 4]])
    np.testing.assert_allclose(flipped[:, 1], 0.0, atol=1e-5)
    assert np.abs(plain[:, 1]).max() > 1.0


def test_the_mirrored_pass_sees_the_mirrored_crop():
    batch = np.zeros((1, 3, 8, 8), dtype=np.float32)
    batch[0, 0, 0, 0], batch[0, 0, 0, 7] = 2.0, 6.0  # left corner 2, right corner 6
    runner = _LeftColumnRunner()
    out = FlipTestRunner(runner).run(batch)
    assert runner.calls == 2 and out.dtype == np.float32
    np.testing.assert_allclose(out[:, [0, 2, 3, 4]], 4.0)  # (2 + 6) / 2
    np.testing.assert_allclose(out[:, 1], (2.0 - 6.0) / 2)  # the mirrored pass's canview x is negated


def test_mirror_output_flips_the_grid_and_negates_canview_x_only():
    out = np.random.default_rng(0).normal(size=(2, 5, 3, 3)).astype(np.float32)
    back = mirror_output(out)
    np.testing.assert_array_equal(back[:, 1], -out[:, 1, :, ::-1])
    np.testing.assert_array_equal(back[:, [0, 2, 3, 4]], out[:, [0, 2, 3, 4], :, ::-1])
    np.testing.assert_array_equal(mirror_output(back), out)


def test_wrapper_keeps_the_session_interface(tmp_path):
    session = StarMapSession(build_tiny_model(tmp_path / "tiny.onnx"), threads=1)
    wrapped = with_flip_test(session, True)
    assert with_flip_test(session, False) is session
    assert wrapped.spec == session.spec and wrapped.input_size == session.input_size
    assert wrapped.path == session.path
    batch = np.random.default_rng(1).normal(size=(3, 3, session.input_size, session.input_size))
    expected = 0.5 * (session.run(batch) + mirror_output(session.run(batch[..., ::-1])))
    np.testing.assert_allclose(wrapped.run(batch), expected, rtol=1e-5, atol=1e-6)


def test_node_parameter_wraps_the_session(tmp_path, monkeypatch):
    import rclpy
    from rclpy.parameter import Parameter

    from starmap_ros.ros.node import StarMapNode

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    model = build_tiny_model(tmp_path / "m.onnx")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    try:
        for enabled in (False, True):
            overrides = [Parameter("model_path", value=str(model)), Parameter("flip_test", value=enabled),
                         Parameter("detections_type", value="none"), Parameter("threads", value=1)]
            node = StarMapNode(context=context, parameter_overrides=overrides)
            try:
                assert isinstance(node._session, FlipTestRunner) is enabled
                assert node._session.path == model and node.get_parameter("flip_test").value is enabled
            finally:
                node.close()
                node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
