"""Shared pieces of the reliability tests: broken ONNX models, bad messages, and an in-process node.

``InProcessNode`` runs the real ``StarMapNode`` in the test process (its own rclpy context and DDS domain, no
executor): tests call its subscription callbacks directly, so every bad input takes the node's own code path
(stamp checks, synchroniser, worker thread, diagnostics counters) without DDS transport or start-up costs.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from starmap_ros.ros.pointcloud import BOX_TABLE_DTYPE
from starmap_ros.runtime.model_spec import INPUT_NAME, OUTPUT_NAME, ModelSpec
from starmap_ros.tools.node_driver import NodeDriver, blob_image, box_table, set_stamp, stamped_box_table, stamped_image
from starmap_ros.tools.node_process import NodeProcess, stop_quietly, write_params_file
from starmap_ros.tools.tiny_model import BOX_TEMPLATES, MIX_WEIGHTS

S, G = 64, 16
GOOD_BOXES = np.array([[20.0, 20.0, 84.0, 84.0], [120.0, 30.0, 180.0, 90.0]])
HEIGHT, WIDTH = 120, 200


def good_image() -> np.ndarray:
    return blob_image(HEIGHT, WIDTH, GOOD_BOXES)


# --- ONNX models --------------------------------------------------------------------------------------------
def _tensor(name: str, channels: int, size: int, elem=TensorProto.FLOAT):
    return helper.make_tensor_value_info(name, elem, ["N", channels, size, size])


def save_model(path, nodes, inputs, outputs, initializers, spec: ModelSpec | None = None) -> Path:
    graph = helper.make_graph(nodes, "starmap_reliability", inputs, outputs, initializer=initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    spec = spec or ModelSpec(input_size=S, output_size=G, templates_json=json.dumps(BOX_TEMPLATES))
    helper.set_model_props(model, spec.to_metadata())
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return Path(path)


def _pool_and_mix(channels: int = 5, weights=None) -> tuple[list, list]:
    w = np.asarray(MIX_WEIGHTS if weights is None else weights, np.float32).reshape(channels, 3, 1, 1)
    nodes = [
        helper.make_node(
            "AveragePool", [INPUT_NAME], ["pooled"], kernel_shape=[S // G] * 2, strides=[S // G] * 2
        ),
        helper.make_node("Conv", ["pooled", "mix_w", "mix_b"], ["mixed"], kernel_shape=[1, 1]),
    ]
    inits = [
        numpy_helper.from_array(w, "mix_w"),
        numpy_helper.from_array(np.zeros(channels, np.float32), "mix_b"),
    ]
    return nodes, inits


def nan_always_model(path) -> Path:
    """Outputs NaN everywhere (the mix times a NaN constant): caught by the warm-up at load."""
    nodes, inits = _pool_and_mix()
    nodes.append(helper.make_node("Mul", ["mixed", "nan"], [OUTPUT_NAME]))
    inits.append(numpy_helper.from_array(np.array([np.nan], np.float32), "nan"))
    return save_model(path, nodes, [_tensor(INPUT_NAME, 3, S)], [_tensor(OUTPUT_NAME, 5, G)], inits)


def nan_when_bright_model(path) -> Path:
    """Finite on the blank warm-up crop, NaN in every channel where the normalised red exceeds 1 (bright red
    blobs): mix + sqrt(1 - red), ONNX Sqrt of a negative number being NaN."""
    nodes, inits = _pool_and_mix()
    nodes += [
        helper.make_node("Conv", ["pooled", "red_w"], ["red"], kernel_shape=[1, 1]),
        helper.make_node("Sub", ["one", "red"], ["headroom"]),
        helper.make_node("Sqrt", ["headroom"], ["root"]),
        helper.make_node("Add", ["mixed", "root"], [OUTPUT_NAME]),
    ]
    inits += [
        numpy_helper.from_array(np.array([1, 0, 0], np.float32).reshape(1, 3, 1, 1), "red_w"),
        numpy_helper.from_array(np.array([1.0], np.float32), "one"),
    ]
    return save_model(path, nodes, [_tensor(INPUT_NAME, 3, S)], [_tensor(OUTPUT_NAME, 5, G)], inits)


def four_channel_model(path) -> Path:
    """A StarMap-like model whose output has 4 channels instead of 5."""
    nodes, inits = _pool_and_mix(4, MIX_WEIGHTS[:4])
    nodes.append(helper.make_node("Identity", ["mixed"], [OUTPUT_NAME]))
    return save_model(path, nodes, [_tensor(INPUT_NAME, 3, S)], [_tensor(OUTPUT_NAME, 4, G)], inits)


def uint8_input_model(path) -> Path:
    """A model whose input is uint8 (N, 3, S, S) instead of float32."""
    nodes, inits = _pool_and_mix()
    nodes[0].input[0] = "as_float"
    nodes.insert(0, helper.make_node("Cast", [INPUT_NAME], ["as_float"], to=TensorProto.FLOAT))
    nodes.append(helper.make_node("Identity", ["mixed"], [OUTPUT_NAME]))
    return save_model(
        path, nodes, [_tensor(INPUT_NAME, 3, S, TensorProto.UINT8)], [_tensor(OUTPUT_NAME, 5, G)], inits
    )


def two_input_model(path) -> Path:
    """A model with a second input ('scale') the node does not feed."""
    nodes, inits = _pool_and_mix()
    nodes.append(helper.make_node("Mul", ["mixed", "scale"], [OUTPUT_NAME]))
    inputs = [_tensor(INPUT_NAME, 3, S), helper.make_tensor_value_info("scale", TensorProto.FLOAT, [1])]
    return save_model(path, nodes, inputs, [_tensor(OUTPUT_NAME, 5, G)], inits)


# --- messages ----------------------------------------------------------------------------------------------
def image_message(image: np.ndarray, stamp_ns: int, encoding: str = "rgb8", **fields):
    """An rclpy sensor_msgs/Image of ``image`` with ``fields`` overriding height/width/step/... afterwards."""
    msg = stamped_image(image, stamp_ns, encoding)
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg


def raw_image(stamp_ns: int, height: int, width: int, encoding: str, step: int, data: bytes, bigendian=0):
    from sensor_msgs.msg import Image

    msg = Image(height=height, width=width, encoding=encoding, step=step, is_bigendian=bigendian)
    msg.data = data
    set_stamp(msg.header, stamp_ns)
    return msg


def table_message(table: np.ndarray, stamp_ns: int):
    return stamped_box_table(table, stamp_ns)


def boxes_message(boxes, stamp_ns: int, scores=None):
    return table_message(box_table(boxes, scores), stamp_ns)


def wrong_fields_table_message(stamp_ns: int):
    """A box-table PointCloud2 without x_max / y_max (named x, y, w, h instead)."""
    table = np.zeros(2, dtype=[("x", "<f4"), ("y", "<f4"), ("w", "<f4"), ("h", "<f4")])
    return table_message(table, stamp_ns)


class StampClock:
    """Increasing stamps near now (ns), 1 ms apart at least, so every message is new to the synchroniser."""

    def __init__(self):
        self.last = 0

    def __call__(self) -> int:
        self.last = max(time.time_ns(), self.last + 1_000_000)
        return self.last


# --- the node in this process ------------------------------------------------------------------------------
class InProcessNode:
    """A real StarMapNode on its own context (domain ``domain_id``); ``feed`` calls its callbacks."""

    def __init__(self, domain_id: int, model_path, **parameters):
        import rclpy
        from rclpy.parameter import Parameter

        from starmap_ros.ros.node import StarMapNode

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # read by rcl at init: stay on this host
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        values = {
            "model_path": str(model_path),
            "detections_type": "box_table",
            "threads": 1,
            "class_names": "box",
            **parameters,
        }
        try:
            self.node = StarMapNode(
                context=self.context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()]
            )
        except Exception:
            rclpy.try_shutdown(context=self.context)
            raise
        self.stamps = StampClock()

    def feed(self, image_msg=None, detections_msg=None, timeout: float = 30.0) -> dict:
        """Deliver messages as the subscriptions would (detections first), wait until the worker is idle,
        move the synchroniser's counters into the stats and return the totals (see ``totals``)."""
        if detections_msg is not None:
            self.node._on_detections(detections_msg)
        if image_msg is not None:
            self.node._on_image(image_msg)
        self.settle(timeout)
        return self.totals()

    def settle(self, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while self.node._in_flight and time.monotonic() < deadline:
            time.sleep(0.005)
        assert not self.node._in_flight, "the node's worker did not finish its frame"

    def totals(self) -> dict:
        """frames_total, drops_total, errors_total, last_error, last_warning, received_total (no reset)."""
        self.node._publish_diagnostics()  # pulls the synchroniser's counters into the stats
        return self.node._stats.snapshot(reset=False)

    def good_pair(self, stamp_ns: int | None = None):
        stamp = self.stamps() if stamp_ns is None else stamp_ns
        return image_message(good_image(), stamp), boxes_message(GOOD_BOXES, stamp)

    def feed_good(self) -> dict:
        """Feed a good frame and check that it was processed (frames_total went up by one)."""
        before = self.totals()["frames_total"]
        after = self.feed(*self.good_pair())
        assert after["frames_total"] == before + 1, f"a good frame was not processed: {after}"
        return after

    def close(self) -> None:
        import rclpy

        self.node.close()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


class DdsSession:
    """A node process and a NodeDriver talking to it, with the steps the DDS tests share."""

    def __init__(self, process: NodeProcess, driver: NodeDriver):
        self.process, self.driver = process, driver
        self.stamps = StampClock()
        self.image = good_image()
        self.sent_images = 0

    def fresh(self):
        """The next /diagnostics message (so its counts include everything done before this call)."""
        return self.driver.wait_diagnostics(lambda d: True, 10.0, "a /diagnostics message")

    def publish(self, image_msg=None, detections_msg=None) -> None:
        self.sent_images += image_msg is not None
        self.driver.publish(image_msg, detections_msg)

    def answer_good(self, table=None, attempts: int = 3, wait_s: float = 10.0) -> tuple[int, int]:
        """Send a good frame (retrying: best-effort transport may lose one) until the node answers within
        ``wait_s``; returns (stamp, poses in the answer)."""
        table = box_table(GOOD_BOXES) if table is None else table
        for _ in range(attempts):
            stamp = self.stamps()
            self.sent_images += 1
            self.driver.send(self.image, table, stamp)
            try:
                self.driver.wait_until(lambda s=stamp: self.driver.answered(s), wait_s, "an answer")
                return stamp, self.driver.answered(stamp)[1]
            except TimeoutError:
                continue
        raise AssertionError(f"no answer to a good frame after {attempts} tries:\n{self.process.log_text()}")

    def until_counted(self, publish, key: str, attempts: int = 5):
        """Call ``publish()`` until /diagnostics counts one more ``key`` (a frame waiting for the worker is
        replaced by the next one, and best-effort transport may lose one); returns that diagnostics."""
        before = self.fresh().count(key)
        for _ in range(attempts):
            publish()
            try:
                return self.wait_count(key, before + 1, timeout=3.0)
            except TimeoutError:
                continue
        raise AssertionError(f"{key} never counted after {attempts} tries:\n{self.process.log_text()}")

    def wait_count(self, key: str, at_least: int, timeout: float = 15.0):
        return self.driver.wait_diagnostics(
            lambda d: d.count(key) >= at_least, timeout, f"{key} >= {at_least} in /diagnostics"
        )

    def close(self) -> tuple[int | None, str]:
        """Close the driver and stop the node with SIGINT; returns (exit status, node log)."""
        if self.driver is not None:
            self.driver.close()
            self.driver = None
        return stop_quietly(self.process), self.process.log_text()


def open_session(folder: Path, domain_id: int, model_path, **parameters) -> DdsSession:
    """Start a node process (box-table detections, one thread, diagnostics every 0.5 s, exact pairing, plus
    ``parameters``) and a driver; returns once the node has answered a first good frame."""
    values = {
        "model_path": str(model_path),
        "detections_type": "box_table",
        "threads": 1,
        "class_names": "box",
        "diagnostics_period": 0.5,
        "sync_slop": 0.0,
        **parameters,
    }
    params = write_params_file(folder / "params.yaml", values)
    process = NodeProcess(params, domain_id, folder / "node.log").start()
    session = DdsSession(process, None)
    try:
        process.wait_ready(90.0)
        session.driver = NodeDriver(domain_id)
        session.driver.wait_for_node(30.0)
        session.answer_good(attempts=10)  # discovery may take a few tries
    except BaseException:
        session.close()
        raise
    return session


def drop_delta(before: dict, after: dict, reason: str) -> int:
    return after["drops_total"].get(reason, 0) - before["drops_total"].get(reason, 0)


def empty_table() -> np.ndarray:
    return np.zeros(0, dtype=BOX_TABLE_DTYPE)
