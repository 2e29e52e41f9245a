"""The package builds the way ROS users build it: colcon in a temporary workspace, then the installed
``lib/starmap_ros/starmap_node`` starts from the sourced workspace, finding its config under share/starmap_ros
through the ament index and the shipped model (here a tiny stand-in) in the install space."""

from __future__ import annotations

import importlib.util
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from starmap_ros.ros.dds_env import dds_environment
from test.runtime.tiny_model import build_tiny_model

REPO = Path(__file__).resolve().parents[2]
DOMAIN_ID = 48
PACKAGE_FILES = ("package.xml", "setup.py", "setup.cfg", "resource", "launch", "config", "starmap_ros")
COLCON_MODULES = ("colcon_core", "colcon_ros", "colcon_python_setup_py")

pytestmark = pytest.mark.slow


def _colcon() -> str | None:
    if any(importlib.util.find_spec(m) is None for m in COLCON_MODULES):
        return None
    beside = Path(sys.executable).parent / "colcon"
    return str(beside) if beside.exists() else shutil.which("colcon")


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    colcon = _colcon()
    if colcon is None:
        pytest.skip(f"colcon is not installed (needs {', '.join(COLCON_MODULES)}: pip install .[dev])")
    ws = tmp_path_factory.mktemp("colcon_ws")
    package = ws / "src" / "starmap_ros"
    package.mkdir(parents=True)
    for name in PACKAGE_FILES:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, package / name, ignore=shutil.ignore_patterns("__pycache__", "*.onnx"))
        else:
            shutil.copy2(source, package / name)
    # the shipped model's place, filled with a tiny stand-in so the default model_path resolves quickly
    build_tiny_model(package / "starmap_ros" / "models" / "starmap_default.onnx", 64, 16)
    env = dds_environment(DOMAIN_ID)
    env["PATH"] = f"{Path(sys.executable).parent}:{env.get('PATH', '')}"
    env.pop("AMENT_PREFIX_PATH", None)
    result = subprocess.run([colcon, "build", "--base-paths", "src"], cwd=ws, env=env, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout}\n{result.stderr}"
    return ws


def _sourced(ws: Path, command: str) -> list[str]:
    return ["bash", "-c", f". '{ws}/install/setup.sh' && {command}"]


def test_install_space_layout(workspace):
    install = workspace / "install" / "starmap_ros"
    assert (install / "lib" / "starmap_ros" / "starmap_node").is_file()
    for relative in ("config/starmap.yaml", "config/fastdds_profile.xml", "launch/starmap.launch.py",
                     "models/starmap_default.onnx", "package.xml"):
        assert (install / "share" / "starmap_ros" / relative).is_file(), relative
    assert (workspace / "install" / "starmap_ros" / "share" / "ament_index" / "resource_index" / "packages"
            / "starmap_ros").is_file()


def test_sourced_workspace_finds_config_through_the_ament_index(workspace, tmp_path):
    probe = ("from starmap_ros.runtime import package_files as pf; print(pf.__file__); "
             "print(pf.share_directory()); print(pf.find_package_file('config/starmap.yaml'))")
    result = subprocess.run(_sourced(workspace, f"'{sys.executable}' -c \"{probe}\""), cwd=tmp_path,
                            capture_output=True, text=True, timeout=120, env=dds_environment(DOMAIN_ID))
    assert result.returncode == 0, result.stderr
    module, share, config = result.stdout.split()
    install = workspace / "install" / "starmap_ros"
    assert module.startswith(str(install)), f"imported {module}, not the installed package"
    assert share == str(install / "share" / "starmap_ros")
    assert config == str(install / "share" / "starmap_ros" / "config" / "starmap.yaml")


def test_installed_node_comes_up_and_stops_cleanly(workspace, tmp_path):
    install = workspace / "install" / "starmap_ros"
    params = install / "share" / "starmap_ros" / "config" / "starmap.yaml"
    command = (f"exec '{install}/lib/starmap_ros/starmap_node' --ros-args --params-file '{params}' "
               f"-p detections_type:=none")
    log = tmp_path / "node.log"
    with open(log, "w") as handle:
        node = subprocess.Popen(_sourced(workspace, command), cwd=tmp_path, env=dds_environment(DOMAIN_ID),
                                stdout=handle, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 90
        while ("starmap_node ready" not in log.read_text() and node.poll() is None
               and time.monotonic() < deadline):
            time.sleep(0.2)
        text = log.read_text()
        assert "starmap_node ready" in text, f"no ready line (exit status {node.poll()}):\n{text}"
        assert f"model {install}" in text, f"the default model was not taken from the install space:\n{text}"
    finally:
        node.send_signal(signal.SIGINT)
        try:
            status = node.wait(timeout=20)
        except subprocess.TimeoutExpired:
            node.kill()
            status = node.wait()
    assert status == 0, log.read_text()
