"""``starmap_lifecycle_node``: the StarMap node as an rclpy managed (lifecycle) node, for nav2-style bring-up.

Run: ``starmap_lifecycle_node --ros-args --params-file config/starmap.yaml`` or
``python -m starmap_ros.ros.lifecycle_node``; then drive it through its lifecycle services
(``~/change_state``, ``~/get_state``; lifecycle_msgs), e.g. ``ros2 lifecycle set /starmap_node configure``.
The node's name is ``starmap_node`` as for the plain node, so the same parameter file and output topics apply.

Transitions (the behaviour is the plain node's, ``node.StarMapNodeBase``; nothing is copied):
- construction (unconfigured): parameters declared, so they can be set before configuring;
- configure: loads the model, builds the pipeline, input gate and worker; /diagnostics starts;
- activate: creates the result publishers, then subscribes to the inputs: output only while active;
- deactivate: unsubscribes, lets the frame in progress finish, destroys the publishers;
- cleanup: stops the worker and diagnostics and unloads the model (back to unconfigured);
- shutdown: from any state, as far down as needed.
A configure or activate that fails (missing model, missing message package) logs the named error and returns
FAILURE, leaving the node in its previous state. The plain ``starmap_node`` stays the default.
"""

from __future__ import annotations

import sys

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from starmap_ros.ros.node import NODE_NAME, StarMapNodeBase, given_arguments
from starmap_ros.ros.node import main as run_main
from starmap_ros.ros.node_startup import StartupError

__all__ = ["StarMapLifecycleNode", "main"]


class StarMapLifecycleNode(StarMapNodeBase, LifecycleNode):
    """The managed node (module docstring). argv, runner and keyword arguments as for ``StarMapNode``."""

    def __init__(self, argv=None, runner=None, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._loaded = self._active = False
        try:
            self._declare(kwargs.get("parameter_overrides"), given_arguments(argv, kwargs), runner)
        except StartupError:
            self.destroy_node()
            raise

    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            self._load()
        except StartupError as error:
            self.get_logger().error(f"configure failed: {error}")
            return TransitionCallbackReturn.FAILURE
        self._loaded = True
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        try:
            self._start_io()
        except StartupError as error:
            self.get_logger().error(f"activate failed: {error}")
            self._stop_io()
            return TransitionCallbackReturn.FAILURE
        self._active = True
        return super().on_activate(state)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._stop_io()
        self._active = False
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._unload()
        self._loaded = False
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        if self._active:
            self.on_deactivate(state)
        if self._loaded:
            self.on_cleanup(state)
        return TransitionCallbackReturn.SUCCESS


def main(args=None) -> int:
    """Entry point of ``starmap_lifecycle_node``; returns the exit status."""
    return run_main(args, node_class=StarMapLifecycleNode, prog="starmap_lifecycle_node")


if __name__ == "__main__":
    sys.exit(main())
