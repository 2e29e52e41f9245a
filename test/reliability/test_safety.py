"""Safety: no unsafe deserialisation or shell in the runtime and training code, validated model paths, and a
node that opens no sockets of its own besides DDS.

The code scan walks the syntax tree of every .py file under starmap_ros/ and training/ (no allow-list: a use
that is really needed must change this test, in review). Forbidden: importing pickle-like modules (pickle,
cPickle, _pickle, dill, cloudpickle, shelve, marshal, joblib); ``torch.load`` without ``weights_only=True``;
``yaml.load``/``yaml.load_all``/``yaml.full_load``/``yaml.unsafe_load`` and yaml's unsafe Loader classes;
``np.load(..., allow_pickle=True)``; ``pandas.read_pickle``; ``shell=True`` in any call; ``os.system``,
``os.popen``, ``os.exec*``, ``os.spawn*``, ``subprocess.getoutput``/``getstatusoutput``; ``eval``/``exec``.
"""

from __future__ import annotations

import ast
import os
import re
import time
from pathlib import Path

import pytest

from starmap_ros.runtime.package_files import resolve_model_path

REPO = Path(__file__).resolve().parents[2]
SCANNED = ("starmap_ros", "training")
PICKLE_MODULES = {"pickle", "cPickle", "_pickle", "dill", "cloudpickle", "shelve", "marshal", "joblib"}
YAML_UNSAFE = {"load", "load_all", "full_load", "full_load_all", "unsafe_load", "unsafe_load_all"}
YAML_LOADERS = {"Loader", "UnsafeLoader", "FullLoader"}
OS_SHELL = {
    "system",
    "popen",
    "execl",
    "execle",
    "execlp",
    "execlpe",
    "execv",
    "execve",
    "execvp",
    "execvpe",
    "spawnl",
    "spawnle",
    "spawnlp",
    "spawnlpe",
    "spawnv",
    "spawnve",
    "spawnvp",
    "spawnvpe",
}


def _dotted(node) -> str:
    """'a.b.c' for a Name/Attribute chain, '' otherwise."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
        return ".".join(reversed(parts))
    return ""


def _keyword(call: ast.Call, name: str):
    return next((k.value for k in call.keywords if k.arg == name), None)


def _is_true(node) -> bool:
    return isinstance(node, ast.Constant) and node.value is True


def _call_problem(call: ast.Call) -> str | None:
    name = _dotted(call.func)
    head, _, last = name.rpartition(".")
    if _is_true(_keyword(call, "shell")):
        return f"{name}(shell=True)"
    if name in ("eval", "exec"):
        return f"{name}()"
    if head == "torch" and last == "load" and not _is_true(_keyword(call, "weights_only")):
        return "torch.load without weights_only=True"
    if head == "yaml" and last in YAML_UNSAFE:
        return f"yaml.{last} (use yaml.safe_load)"
    if head in ("np", "numpy") and last == "load" and _is_true(_keyword(call, "allow_pickle")):
        return "np.load(allow_pickle=True)"
    if (
        last == "read_pickle"
        or (head == "os" and last in OS_SHELL)
        or (head == "subprocess" and last in ("getoutput", "getstatusoutput"))
    ):
        return f"{name}()"
    loader = _dotted(_keyword(call, "Loader")) if _keyword(call, "Loader") is not None else ""
    if loader.rpartition(".")[2] in YAML_LOADERS:
        return f"Loader={loader}"
    return None


def problems_in_source(source: str, filename: str = "<source>") -> list[str]:
    """Every forbidden construct in ``source`` as 'file:line: what'."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        what = None
        if isinstance(node, ast.Import):
            bad = [a.name for a in node.names if a.name.split(".")[0] in PICKLE_MODULES]
            what = f"import {', '.join(bad)}" if bad else None
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in PICKLE_MODULES:
            what = f"from {node.module} import ..."
        elif isinstance(node, ast.ImportFrom) and node.module == "os":
            bad = [a.name for a in node.names if a.name in OS_SHELL]
            what = f"from os import {', '.join(bad)}" if bad else None
        elif isinstance(node, ast.Call):
            what = _call_problem(node)
        if what:
            found.append(f"{filename}:{node.lineno}: {what}")
    return found


def _scanned_files() -> list[Path]:
    return sorted(p for folder in SCANNED for p in (REPO / folder).rglob("*.py"))


def test_runtime_and_training_code_have_no_unsafe_loading_or_shell():
    files = _scanned_files()
    assert len(files) > 20 and any(p.name == "node.py" for p in files)
    found = [
        problem
        for path in files
        for problem in problems_in_source(path.read_text(), str(path.relative_to(REPO)))
    ]
    assert not found, "unsafe constructs:\n" + "\n".join(found)


@pytest.mark.parametrize(
    "snippet",
    [
        "import pickle",
        "import dill as d",
        "from shelve import open",
        "import joblib",
        "torch.load(path)",
        "torch.load(path, weights_only=False)",
        "yaml.load(text)",
        "yaml.unsafe_load(text)",
        "yaml.load(text, Loader=yaml.FullLoader)",
        "np.load(p, allow_pickle=True)",
        "pd.read_pickle(p)",
        "subprocess.run(cmd, shell=True)",
        "os.system('ls')",
        "os.popen('ls')",
        "from os import system",
        "subprocess.getoutput('ls')",
        "eval(text)",
        "exec(text)",
        "os.execvp('ls', ['ls'])",
    ],
)
def test_the_scan_catches_each_forbidden_construct(snippet):
    assert problems_in_source(snippet), snippet


@pytest.mark.parametrize(
    "snippet",
    [
        "torch.load(path, weights_only=True)",
        "yaml.safe_load(text)",
        "np.load(p)",
        "subprocess.run(['ls'])",
        "model.eval()",
        "json.load(f)",
    ],
)
def test_the_scan_allows_the_safe_forms(snippet):
    assert problems_in_source(snippet) == [], snippet


@pytest.mark.parametrize(
    "value, text",
    [
        ("/nonexistent/model.onnx", "does not exist"),
        ("relative/missing.onnx", "does not exist"),
        ("model\x00.onnx", "NUL byte"),
        ("/dev/null", "not a regular file"),
    ],
)
def test_model_path_validation_names_the_problem(value, text):
    with pytest.raises(FileNotFoundError, match=text) as error:
        resolve_model_path(value)
    assert "model_path" in str(error.value)


def test_model_path_directory_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="is a directory"):
        resolve_model_path(str(tmp_path))


def _socket_inodes(pid: int) -> set[str]:
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        match = re.fullmatch(r"socket:\[(\d+)\]", target)
        if match:
            inodes.add(match.group(1))
    return inodes


def _sockets_by_table(pid: int) -> dict[str, int]:
    inodes, counts = _socket_inodes(pid), {}
    for table in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            if line.split()[9] in inodes:
                counts[table] = counts.get(table, 0) + 1
    return counts


@pytest.mark.slow
def test_the_node_has_no_tcp_sockets_only_dds_udp(tmp_path):
    from starmap_ros.tools.node_process import NodeProcess, write_params_file
    from starmap_ros.tools.tiny_model import write_tiny_model

    params = write_params_file(
        tmp_path / "p.yaml",
        {"model_path": str(write_tiny_model(tmp_path / "t.onnx")), "detections_type": "box_table"},
    )
    process = NodeProcess(params, 86, tmp_path / "node.log").start()
    try:
        process.wait_ready(90.0)
        time.sleep(1.0)
        counts = _sockets_by_table(process.pid)
    finally:
        status = process.stop()
    assert status == 0
    assert counts.get("udp", 0) >= 2, counts  # DDS discovery and data
    assert not counts.get("tcp") and not counts.get("tcp6"), f"the node opened TCP sockets: {counts}"
