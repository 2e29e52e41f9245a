"""The launch file launched: ``launch/starmap.launch.py`` evaluated with launch arguments (by the stand-in
interpreter of ``launch_harness`` where launch and launch_ros are not installable, which is the case on PyPI
and Debian), the node it describes started, and the running node checked for the file's parameters and the
remapped topics. Also: the parameter file and the node's declared parameters agree, and the parameter checks
behave."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from starmap_ros.ros.dds_env import dds_environment
from starmap_ros.ros.parameters import (
    PARAMETER_NAMES,
    PARAMETERS,
    SPECS,
    NodeSettings,
    descriptor_for,
    parse_class_names,
    parse_object_sizes,
)
from starmap_ros.tools.node_driver import NodeDriver, blob_image, box_table
from starmap_ros.tools.node_process import stop_quietly, write_params_file
from starmap_ros.tools.tiny_model import write_tiny_model
from test.ros.launch_harness import launch_process, plan_launch, real_launch_available, real_launch_process

REPO = Path(__file__).resolve().parents[2]
PACKAGE = "starmap_ros"
DOMAIN_ID = 49  # unique among the tests (grep DOMAIN_ID)
PARAMS_FILE = REPO / "config" / "starmap.yaml"
STAND_IN = pytest.mark.skipif(real_launch_available(), reason="the real launch packages run the file instead")


def _yaml_parameters() -> tuple[str, dict]:
    config = yaml.safe_load(PARAMS_FILE.read_text())
    assert len(config) == 1, f"{PARAMS_FILE} should configure one node"
    (key, body), = config.items()
    return key, body["ros__parameters"]


def _node_executable() -> list[str]:
    """What the installed ``starmap_node`` script runs: setup.py's entry point ``starmap_ros.ros.node:main``,
    as ``python -m starmap_ros.ros.node`` with this interpreter (an installed script may predate the checkout:
    an editable install keeps the entry point of the day it was installed)."""
    return [sys.executable, "-m", "starmap_ros.ros.node"]


def test_the_node_executable_is_the_entry_point_of_setup_py():
    source = (REPO / "setup.py").read_text()
    assert '"starmap_node = starmap_ros.ros.node:main"' in source, "setup.py's starmap_node entry point moved"


@pytest.fixture
def prefix(tmp_path, monkeypatch) -> Path:
    """An install prefix as colcon lays it out, pointing at the checkout: the ament index marker,
    share/starmap_ros/{config,launch,models} and lib/starmap_ros/starmap_node (a script running
    ``_node_executable``); AMENT_PREFIX_PATH names it."""
    root = tmp_path / "prefix"
    marker = root / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
    marker.parent.mkdir(parents=True)
    marker.write_text("")
    share = root / "share" / PACKAGE
    share.mkdir(parents=True)
    for name, target in (("config", REPO / "config"), ("launch", REPO / "launch"),
                         ("models", REPO / PACKAGE / "models")):
        (share / name).symlink_to(target, target_is_directory=True)
    executable = root / "lib" / PACKAGE / "starmap_node"
    executable.parent.mkdir(parents=True)
    command = " ".join(f'"{part}"' for part in _node_executable())
    executable.write_text(f'#!/bin/sh\nexec {command} "$@"\n')
    executable.chmod(0o755)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(root))
    return root


def _launch_file(prefix: Path) -> Path:
    return prefix / "share" / PACKAGE / "launch" / "starmap.launch.py"


@STAND_IN
def test_launch_file_defaults_start_one_node_with_the_param_file_and_the_profile(prefix):
    environment = {k: v for k, v in os.environ.items() if "PROFILES_FILE" not in k}
    plan = plan_launch(_launch_file(prefix), {}, environment)
    share = prefix / "share" / PACKAGE
    assert plan.arguments == {"params_file": f"{share}/config/starmap.yaml", "namespace": "", "image": "image",
                              "detections": "detections", "use_fastdds_profile": "true"}
    (node,) = plan.nodes
    assert node.command == [f"{prefix}/lib/{PACKAGE}/starmap_node", "--ros-args", "-r", "__node:=starmap_node",
                            "-r", "__ns:=/", "--params-file", f"{share}/config/starmap.yaml",
                            "-r", "image:=image", "-r", "detections:=detections"]
    profile = f"{share}/config/fastdds_profile.xml"
    assert node.environment["FASTRTPS_DEFAULT_PROFILES_FILE"] == profile
    assert node.environment["FASTDDS_DEFAULT_PROFILES_FILE"] == profile
    for path in (profile, f"{share}/config/starmap.yaml"):
        assert Path(path).resolve().is_file(), f"the launch file refers to {path}, which does not exist"
    assert Path(f"{share}/config/starmap.yaml").resolve() == PARAMS_FILE.resolve()


@STAND_IN
def test_launch_arguments_reach_the_command_and_the_profile_switch(prefix):
    environment = {k: v for k, v in os.environ.items() if "PROFILES_FILE" not in k}
    arguments = {"namespace": "cam", "image": "/camera/color/image_raw", "detections": "/detector/boxes",
                 "params_file": "/tmp/mine.yaml", "use_fastdds_profile": "False"}
    (node,) = plan_launch(_launch_file(prefix), arguments, environment).nodes
    assert node.command[1:] == ["--ros-args", "-r", "__node:=starmap_node", "-r", "__ns:=/cam",
                                "--params-file", "/tmp/mine.yaml", "-r", "image:=/camera/color/image_raw",
                                "-r", "detections:=/detector/boxes"]
    assert not any("PROFILES_FILE" in key for key in node.environment)
    with pytest.raises(ValueError, match="not declared"):
        plan_launch(_launch_file(prefix), {"image_topic": "/x"}, environment)
    with pytest.raises(ValueError, match="IfCondition"):
        plan_launch(_launch_file(prefix), {"use_fastdds_profile": "maybe"}, environment)


def _start_through_the_launch_file(prefix: Path, arguments: dict, tmp_path: Path):
    environment = dds_environment(DOMAIN_ID, profile=False)  # the launch file sets the profile itself
    environment["AMENT_PREFIX_PATH"] = str(prefix)
    log = tmp_path / "launch.log"
    if real_launch_available():
        return real_launch_process(_launch_file(prefix), arguments, environment, log, cwd=REPO).start()
    (node,) = plan_launch(_launch_file(prefix), arguments, environment).nodes
    return launch_process(node, log, cwd=REPO).start()


@pytest.mark.slow
def test_launch_file_starts_the_node_with_its_parameters_and_remapped_topics(prefix, tmp_path):
    params = write_params_file(tmp_path / "params.yaml", {
        "model_path": str(write_tiny_model(tmp_path / "tiny.onnx")), "detections_type": "box_table",
        "threads": 1, "class_names": "chair", "peak_threshold": 0.2, "diagnostics_period": 0.5})
    topics = {"image": "/camera/color/image_raw", "detections": "/detector/boxes"}
    process = _start_through_the_launch_file(prefix, {"params_file": str(params), "namespace": "cam", **topics},
                                             tmp_path)
    driver = None
    try:
        process.wait_ready(90.0)
        driver = NodeDriver(DOMAIN_ID, "cam/starmap_node", image_topic=topics["image"],
                            detections_topic=topics["detections"])

        driver.wait_until(lambda: ("starmap_node", "/cam") in driver.node.get_node_names_and_namespaces(), 30.0,
                          "the node /cam/starmap_node in the ROS graph")

        def subscriptions():
            return {name for name, _ in driver.node.get_subscriber_names_and_types_by_node("starmap_node", "/cam")}

        found = driver.wait_until(lambda: set(topics.values()) <= subscriptions() and subscriptions(), 30.0,
                                  "the node's subscriptions to the remapped topics")
        assert "/cam/image" not in found and "/cam/detections" not in found
        values = driver.get_parameters("peak_threshold", "class_names", "detections_type", "threads")
        assert values == {"peak_threshold": 0.2, "class_names": "chair", "detections_type": "box_table",
                          "threads": 1}
        driver.wait_for_node(30.0)
        boxes = np.array([[20.0, 20.0, 84.0, 84.0]])
        for _ in range(10):  # discovery of the new publishers may swallow the first frames
            stamp = driver.send(blob_image(120, 200, boxes), box_table(boxes))
            try:
                answer = driver.wait_until(lambda s=stamp: driver.answered(s), 3.0, "an answer on ~/poses")
                break
            except TimeoutError:
                continue
        else:
            raise AssertionError(f"no answer on /cam/starmap_node/poses:\n{process.log_text()}")
        assert answer[1] == 1  # one pose for the one box
    finally:
        if driver is not None:
            driver.close()
        status = stop_quietly(process)
    log = process.log_text()
    assert "starmap_node ready" in log and "XMLPARSER" not in log, log
    assert status == 0, f"exit status {status}\n{log}"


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
