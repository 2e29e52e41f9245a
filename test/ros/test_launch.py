"""The launch file, the parameter file and the node's declared parameters agree (launch_ros is not installable
here, so the launch file is read as source), and the parameter checks behave."""

from __future__ import annotations

import ast
import math
import os
from pathlib import Path

import pytest
import yaml

from starmap_ros.ros.parameters import (
    PARAMETER_NAMES,
    PARAMETERS,
    SPECS,
    NodeSettings,
    descriptor_for,
    parse_class_names,
    parse_object_sizes,
)

REPO = Path(__file__).resolve().parents[2]
LAUNCH = REPO / "launch" / "starmap.launch.py"


def _launch_tree() -> ast.Module:
    return ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))


def _constant_path(tree: ast.Module, name: str) -> str:
    """The value of a module-level ``NAME = os.path.join("a", "b")`` (or a string) in the launch file."""
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == name for t in node.targets):
            value = node.value
            if isinstance(value, ast.Constant):
                return value.value
            if isinstance(value, ast.Call) and ast.unparse(value.func) == "os.path.join":
                return os.path.join(*(ast.literal_eval(a) for a in value.args))
    raise AssertionError(f"{LAUNCH.name} has no module-level {name} = os.path.join(...)")


def _node_call(tree: ast.Module) -> dict[str, str]:
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and ast.unparse(n.func) == "Node"]
    assert len(calls) == 1, "the launch file should start exactly one Node"
    return {k.arg: ast.unparse(k.value) for k in calls[0].keywords}


def _yaml_parameters() -> tuple[str, dict]:
    params_file = REPO / _constant_path(_launch_tree(), "PARAMS_FILE")
    config = yaml.safe_load(params_file.read_text())
    assert len(config) == 1, f"{params_file} should configure one node"
    (key, body), = config.items()
    return key, body["ros__parameters"]


def test_launch_file_compiles_and_starts_the_node_with_the_param_file():
    tree = _launch_tree()
    compile(tree, str(LAUNCH), "exec")
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    call = _node_call(tree)
    assert call["package"] == "PACKAGE"
    assert call["executable"] == "'starmap_node'" and call["name"] == "'starmap_node'"
    assert call["parameters"] == "[LaunchConfiguration('params_file')]"
    source = LAUNCH.read_text()
    assert "os.path.join(share, PARAMS_FILE)" in source, "params_file must default to share/<PARAMS_FILE>"
    for name in ("PARAMS_FILE", "FASTDDS_PROFILE"):
        path = REPO / _constant_path(tree, name)
        assert path.is_file(), f"{LAUNCH.name} refers to {path}, which does not exist"


def test_param_file_keys_equal_the_declared_parameters():
    key, params = _yaml_parameters()
    assert key.endswith("starmap_node"), f"parameter file key {key!r} does not address starmap_node"
    assert set(params) == set(PARAMETER_NAMES), (
        f"only in YAML: {sorted(set(params) - set(PARAMETER_NAMES))}; "
        f"only declared: {sorted(set(PARAMETER_NAMES) - set(params))}")


def test_param_file_values_are_the_declared_defaults_and_pass_the_checks():
    _, params = _yaml_parameters()
    for name, value in params.items():
        spec = SPECS[name]
        # rclpy refuses a YAML integer for a double parameter at declare time: floats need a decimal point
        assert type(value) is type(spec.default), f"{name}: YAML {value!r} is not a {type(spec.default)}"
        assert value == spec.default, f"{name}: YAML {value!r} differs from the default {spec.default!r}"
    settings = NodeSettings.from_values(params)
    config = settings.decode_config()
    assert config.keypoint_id_max_distance is None and config.max_peaks is None


def test_descriptors_have_descriptions_ranges_and_read_only_flags():
    structural = {"model_path", "input_size", "threads", "detections_type", "sync_slop", "sync_queue_size"}
    for spec in PARAMETERS:
        descriptor = descriptor_for(spec)
        assert descriptor.description and descriptor.name == spec.name
        assert descriptor.read_only == (spec.name in structural or spec.read_only)
        if spec.limits is not None:
            ranges = list(descriptor.floating_point_range) + list(descriptor.integer_range)
            assert len(ranges) == 1 and ranges[0].from_value <= spec.default <= ranges[0].to_value
    assert structural <= {p.name for p in PARAMETERS if p.read_only}
    assert "peak_threshold" in {p.name for p in PARAMETERS if not p.read_only}


def test_settings_reject_bad_values_naming_them():
    _, params = _yaml_parameters()
    settings = NodeSettings.from_values(params)
    assert settings.with_values({"peak_threshold": 0.2}).decode_config().peak_threshold == 0.2
    bad = (({"peak_threshold": 1.5}, "peak_threshold"), ({"solver": "ransac"}, "solver"),
           ({"detections_type": "yolo"}, "detections_type"), ({"max_detections": 0}, "max_det"),
           ({"crop_scale": "big"}, "crop_scale"), ({"object_sizes": "car=-1"}, "object_sizes"))
    for change, message in bad:
        with pytest.raises(ValueError, match=message):
            settings.with_values(change)
    with pytest.raises(ValueError, match="missing"):
        NodeSettings.from_values({"model_path": ""})


def test_comma_separated_maps():
    assert parse_class_names("chair, car,,sofa") == {"0": "chair", "1": "car", "3": "sofa"}
    assert parse_class_names("") == {}
    sizes = parse_object_sizes("car=4.2, chair = 0.9")
    assert sizes["car"] == 4.2 and math.isclose(sizes["chair"], 0.9)
    with pytest.raises(ValueError, match="category=metres"):
        parse_object_sizes("car")
