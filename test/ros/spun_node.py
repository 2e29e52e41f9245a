"""A node class running in this test process on its own rclpy context, spun by an executor thread.

The in-process DDS tests inject runners (``StarMapNode(runner=...)``) or drive the lifecycle node, and still talk
to the node only through DDS messages and services (a ``NodeDriver``).
"""

from __future__ import annotations

import threading


class SpunNode:
    """``node_class(context=..., parameter_overrides=..., [runner=...])`` on domain ``domain_id``, spun in a
    daemon thread until ``close``."""

    def __init__(self, node_class, parameters: dict, domain_id: int, runner=None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        overrides = [Parameter(k, value=v) for k, v in parameters.items()]
        extra = {} if runner is None else {"runner": runner}
        self.node = node_class(context=self.context, parameter_overrides=overrides, **extra)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.thread.join(timeout=5.0)
        self.node.close()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
