"""What the node needs before it can run, each failure a ``StartupError`` that says what to do.

Its settings (declared parameters, with the fix for a wrongly typed value), the detections message type of
``detections_type`` (vision_msgs may be missing from a ROS install), the model (``model_path`` /
``precision``, checked against ``input_size``), and a warning about parameter names it was given but does not
declare (``parameter_sources``).
"""

from __future__ import annotations

from rclpy.exceptions import InvalidParameterTypeException, ParameterException

from starmap_ros.ros.detection_messages import boxes_from_box_table, boxes_from_detection2d_array
from starmap_ros.ros.parameter_sources import given_parameter_names, unknown_parameter_names
from starmap_ros.ros.parameters import SPECS, NodeSettings, declare_parameters
from starmap_ros.runtime.flip_test import FlipTestRunner, with_flip_test
from starmap_ros.runtime.session import ModelLoadError, StarMapSession


class StartupError(RuntimeError):
    """The node cannot start (bad parameter, missing model or message package); the text says what to do."""


def read_settings(node) -> NodeSettings:
    """Declare the parameters on ``node`` and return the validated settings."""
    try:
        return declare_parameters(node)
    except InvalidParameterTypeException as error:
        hint = "write floats with a decimal point, e.g. 2.0" if "'INTEGER', expecting type 'DOUBLE'" in \
            str(error) else "give it a value of the declared type, as in config/starmap.yaml"
        raise StartupError(f"invalid parameter type: {error} ({hint})") from error
    except (ValueError, ParameterException) as error:
        raise StartupError(f"invalid parameters: {error}") from error


def warn_unknown_parameters(node, overrides, argv) -> None:
    """Warn about given parameter names the node does not declare (rclpy would ignore them in silence,
    leaving the default in force). overrides: the constructor's Parameters; argv: the command line."""
    given = given_parameter_names(overrides, argv, node.get_fully_qualified_name())
    unknown = unknown_parameter_names(given, SPECS)
    if unknown:
        node.get_logger().warning(f"ignoring unknown parameter(s) {unknown}: check the spelling against "
                                  f"config/starmap.yaml (their defaults stay in force)")


def detections_interface(kind: str):
    """(message class, converter to Boxes) for ``detections_type``; (None, None) for "none"."""
    if kind == "box_table":
        from sensor_msgs.msg import PointCloud2

        return PointCloud2, boxes_from_box_table
    if kind == "vision_msgs":
        try:
            from vision_msgs.msg import Detection2DArray
        except ImportError as error:
            raise StartupError("detections_type is 'vision_msgs' but the vision_msgs package is not "
                               "installed: install it (ros-jazzy-vision-msgs), or set detections_type to "
                               "'box_table' (a PointCloud2 box table) or 'none' (the whole image is one "
                               "object)") from error
        return Detection2DArray, boxes_from_detection2d_array
    return None, None


def load_model(settings: NodeSettings) -> StarMapSession | FlipTestRunner:
    """The ONNX session of ``model_path`` / ``precision``, checked against ``input_size``; wrapped in the flip
    test (``runtime.flip_test``) when ``flip_test`` is set."""
    try:
        path = settings.model_file()
        session = StarMapSession(path, threads=settings.threads)
    except (FileNotFoundError, ModelLoadError) as error:
        raise StartupError(f"cannot load the model (parameter model_path = '{settings.model_path}', "
                           f"precision = '{settings.precision}'): {error}") from error
    if settings.input_size and settings.input_size != session.input_size:
        raise StartupError(f"parameter input_size = {settings.input_size} but the model {path} takes "
                           f"{session.input_size} px crops: set input_size to 0 or {session.input_size}")
    return with_flip_test(session, settings.flip_test)
