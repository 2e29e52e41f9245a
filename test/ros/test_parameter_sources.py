"""The parameter names the node was started with (for the misspelt-name warning), found without private rclpy
API: constructor overrides, ``-p`` and the ``--params-file`` entries that apply to the node."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from starmap_ros.ros.parameter_sources import (
    given_parameter_names,
    node_key_matches,
    ros_argument_tokens,
    unknown_parameter_names,
)
from starmap_ros.ros.parameters import SPECS


@pytest.mark.parametrize(("key", "name", "applies"), [
    ("/**", "/ns/starmap_node", True),
    ("/**/starmap_node", "/starmap_node", True),
    ("/**/starmap_node", "/a/b/starmap_node", True),
    ("starmap_node", "/starmap_node", True),
    ("/starmap_node", "/ns/starmap_node", False),
    ("/ns/*", "/ns/starmap_node", True),
    ("/ns/*", "/other/starmap_node", False),
    ("/**/other_node", "/starmap_node", False),
])
def test_params_file_node_keys_match_as_rcl_does(key, name, applies):
    assert node_key_matches(key, name) is applies


def test_ros_argument_sections_only():
    argv = ["prog", "-p", "outside:=1", "--ros-args", "-p", "a:=1", "--", "user", "--ros-args", "-r", "x:=y"]
    assert ros_argument_tokens(argv) == ["-p", "a:=1", "-r", "x:=y"]


def test_names_from_overrides_flags_and_matching_file_entries(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text("/**/starmap_node:\n  ros__parameters:\n    peak_treshold: 0.3\n    qos_overrides:\n"
                      "      /image:\n        subscription:\n          depth: 5\n"
                      "other_node:\n  ros__parameters:\n    not_for_us: 1\n")
    argv = ["starmap_node", "--ros-args", "--params-file", str(params), "-p", "max_peak:=3",
            "--param", "threads:=1", "-r", "image:=/cam/image"]
    given = given_parameter_names([SimpleNamespace(name="crop_scal")], argv, "/starmap_node")
    assert given == {"crop_scal", "peak_treshold", "qos_overrides./image.subscription.depth", "max_peak",
                     "threads"}
    assert unknown_parameter_names(given | {"use_sim_time"}, SPECS) == ["crop_scal", "max_peak",
                                                                         "peak_treshold"]


def test_an_unreadable_params_file_gives_no_names(tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("starmap_node: [unclosed\n")
    argv = ["--ros-args", "--params-file", str(broken), "--params-file", str(tmp_path / "missing.yaml")]
    assert given_parameter_names(None, argv, "/starmap_node") == set()
