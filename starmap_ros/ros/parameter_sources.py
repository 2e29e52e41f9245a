"""Which parameter names the node was started with, read through public rclpy API only.

rclpy drops an override that no declaration claims, in silence, so a misspelt name in a params file or a
``-p`` leaves the default in force. The node warns about such names; this module finds the names it was
given: the ``parameter_overrides`` passed to its constructor, ``-p/--param NAME:=VALUE`` in the ROS
arguments, and the entries of each ``--params-file`` whose node key matches the node's fully qualified name
(``/**`` matches any namespace depth, ``*`` one name; a key without a leading slash is taken from the root,
as rcl does). Nested YAML maps give dotted names (``qos_overrides./image.subscription.depth``). A file that
cannot be read gives no names: rcl has already refused it at ``rclpy.init``.
"""

from __future__ import annotations

import re

ROS_ARGS_START, ROS_ARGS_END = "--ros-args", "--"
PARAM_FLAGS = ("-p", "--param")
PARAMS_FILE_FLAG = "--params-file"
BUILTIN_PARAMETERS = ("use_sim_time", "start_type_description_service")


def ros_argument_tokens(argv) -> list[str]:
    """The tokens inside ``--ros-args ... [--]`` sections of a command line (several sections allowed)."""
    tokens, inside = [], False
    for arg in argv or ():
        if arg == ROS_ARGS_START:
            inside = True
        elif arg == ROS_ARGS_END:
            inside = False
        elif inside:
            tokens.append(str(arg))
    return tokens


def node_key_matches(key: str, fully_qualified_name: str) -> bool:
    """True when a params-file node key (e.g. ``/**/starmap_node``, ``starmap_node``, ``/ns/*``) applies to
    the node ``fully_qualified_name`` (e.g. ``/ns/starmap_node``)."""
    parts = [p for p in str(key).strip().split("/") if p]
    pattern = "".join("(/[^/]+)*" if p == "**" else "/" + re.escape(p).replace(r"\*", "[^/]+") for p in parts)
    return re.fullmatch(pattern or "/", fully_qualified_name) is not None


def _flatten(values: dict, prefix: str = "") -> list[str]:
    names = []
    for name, value in values.items():
        full = f"{prefix}{name}"
        names += _flatten(value, full + ".") if isinstance(value, dict) else [full]
    return names


def params_file_names(path: str, fully_qualified_name: str) -> list[str]:
    """Parameter names a ``--params-file`` gives the node (empty when the file cannot be read)."""
    import yaml

    try:
        with open(path, encoding="utf-8") as stream:
            document = yaml.safe_load(stream)
    except (OSError, yaml.YAMLError):
        return []
    if not isinstance(document, dict):
        return []
    names = []
    for key, entry in document.items():
        if node_key_matches(key, fully_qualified_name) and isinstance(entry, dict) \
                and isinstance(entry.get("ros__parameters"), dict):
            names += _flatten(entry["ros__parameters"])
    return names


def given_parameter_names(overrides, argv, fully_qualified_name: str) -> set[str]:
    """Names from constructor ``overrides`` (rclpy Parameters), ``-p`` and ``--params-file`` in ``argv``."""
    names = {str(p.name) for p in overrides or ()}
    tokens = ros_argument_tokens(argv)
    for flag, value in zip(tokens, tokens[1:]):
        if flag in PARAM_FLAGS and ":=" in value:
            names.add(value.split(":=", 1)[0])
        elif flag == PARAMS_FILE_FLAG:
            names.update(params_file_names(value, fully_qualified_name))
    return names


def unknown_parameter_names(given, declared) -> list[str]:
    """Sorted names in ``given`` that are neither ``declared``, rclpy's own, nor QoS overrides."""
    return sorted(name for name in given if name not in declared and name not in BUILTIN_PARAMETERS
                  and not name.startswith("qos_overrides."))
