"""The layer contract, checked on the import graph of the files themselves (parsed, never imported).

Rules (arrows point one way: ros and bag use runtime, runtime uses core, never back):
- core (``starmap_ros/core/``) and runtime (``starmap_ros/runtime/``, with the facade ``starmap_ros/starmap.py``
  and ``starmap_ros/__init__.py``) import nothing of ROS (rclpy, rcl_interfaces, builtin_interfaces, any
  ``*_msgs`` or ``*_interfaces`` package), nor rosbags, torch, ``training``, ``starmap_ros.ros``,
  ``starmap_ros.bag`` or ``starmap_ros.tools``;
- core additionally imports neither ``starmap_ros.runtime`` (nor the facade) nor onnxruntime.
Every import counts: module level, inside functions, relative, ``from pkg import module``, and
``importlib.import_module("name")`` with a literal name. The check is transitive over the package's own files: a
core module importing another core module that imports rclpy fails too, and the message gives the chain.

Parent packages: importing ``starmap_ros.core.decode`` also runs ``starmap_ros/__init__.py`` and
``starmap_ros/core/__init__.py``; those files are checked themselves (they are in the checked set), so the graph
needs no implicit edges to them (the root ``__init__`` imports the facade lazily, inside ``__getattr__``).

``training/`` may use core, runtime and ``starmap_ros.bag`` (``training.demo_bag`` writes the demo bag with the
bag layer's writer and typestore, ``starmap_ros.bag.writer.bag_typestore``) but never imports
``starmap_ros.ros`` or rclpy directly.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PACKAGE = "starmap_ros"

ROS_TOP_LEVEL = {"rclpy", "rcl_interfaces", "builtin_interfaces", "rosbags", "torch", "training"}
SHELLS = ("starmap_ros.ros", "starmap_ros.bag", "starmap_ros.tools")
CORE_ONLY = ("starmap_ros.runtime", "starmap_ros.starmap", "onnxruntime")
TRAINING_FORBIDDEN = ("starmap_ros.ros", "rclpy")


@dataclass(frozen=True)
class Import:
    """One import statement's target: the absolute module name, the file and line it is written on."""

    module: str
    file: Path
    line: int


def _within(module: str, prefixes) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def forbidden_for_runtime(module: str) -> bool:
    top = module.split(".")[0]
    return (top in ROS_TOP_LEVEL or top.endswith("_msgs") or top.endswith("_interfaces")
            or _within(module, SHELLS))


def forbidden_for_core(module: str) -> bool:
    return forbidden_for_runtime(module) or _within(module, CORE_ONLY)


class PackageFiles:
    """The .py files of the package below ``root`` (a folder holding ``starmap_ros/``), by module name."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.files: dict[str, Path] = {}
        for path in sorted((self.root / PACKAGE).rglob("*.py")):
            parts = list(path.relative_to(self.root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            self.files[".".join(parts)] = path

    def module_of(self, path: Path) -> str:
        return next(name for name, p in self.files.items() if p == path)

    def is_package(self, module: str) -> bool:
        return module in self.files and self.files[module].name == "__init__.py"

    def own(self, module: str) -> str | None:
        """The package module (or its nearest existing parent) that importing ``module`` runs, or None."""
        while module and module not in self.files:
            module = module.rpartition(".")[0]
        return module or None

    def imports(self, path: Path) -> list[Import]:
        """Every import written in the file ``path``, resolved to absolute module names."""
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        module = self.module_of(path)
        package = module if self.is_package(module) else module.rpartition(".")[0]
        found = []
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                found += [Import(alias.name, path, node.lineno) for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _absolute(node, package, path)
                for alias in node.names:  # ``from pkg import module`` imports pkg.module when that is a module
                    candidate = f"{base}.{alias.name}"
                    ours = _within(base, (PACKAGE,)) and candidate in self.files
                    found.append(Import(candidate if ours else base, path, node.lineno))
            elif isinstance(node, ast.Call) and _is_dynamic_import(node):
                found.append(Import(node.args[0].value, path, node.lineno))
        return found


def _absolute(node: ast.ImportFrom, package: str, path: Path) -> str:
    if not node.level:
        return node.module
    parts = package.split(".")
    if node.level - 1 >= len(parts):
        raise AssertionError(f"{path}:{node.lineno}: relative import beyond the top-level package")
    base = ".".join(parts[: len(parts) - node.level + 1])
    return f"{base}.{node.module}" if node.module else base


def _is_dynamic_import(node: ast.Call) -> bool:
    name = ast.unparse(node.func)
    literal = node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
    return bool(literal) and name in ("importlib.import_module", "import_module", "__import__")


def _rel(path: Path, root: Path) -> str:
    return str(path.relative_to(root))


def contract_violations(root: Path) -> list[str]:
    """Every broken rule below ``root`` (a folder holding ``starmap_ros/``), as 'file:line: ...' lines."""
    files = PackageFiles(root)
    layers = {name: forbidden_for_core for name in files.files if _within(name, ("starmap_ros.core",))}
    runtime = ("starmap_ros.runtime", "starmap_ros.starmap")
    layers.update({name: forbidden_for_runtime for name in files.files
                   if _within(name, runtime) or name == PACKAGE})
    graph = {name: files.imports(path) for name, path in files.files.items()}
    problems = []
    for name in sorted(layers):
        problems += _walk(name, layers[name], graph, files, root)
    return problems


def _walk(start: str, forbidden, graph: dict, files: PackageFiles, root: Path) -> list[str]:
    """Depth-first over ``start``'s own imports; a forbidden target is reported with the chain that reaches
    it (the walk does not enter forbidden modules: their edge is the violation)."""
    problems, seen = [], {start}
    stack = [(start, [])]
    while stack:
        module, chain = stack.pop()
        for edge in graph.get(module, []):
            here = f"{_rel(edge.file, root)}:{edge.line}"
            if forbidden(edge.module):
                via = "".join(f" via {step}" for step in chain)
                problems.append(f"{here}: {start} must not import {edge.module}{via}")
                continue
            own = files.own(edge.module) if _within(edge.module, (PACKAGE,)) else None
            if own is not None and own not in seen:
                seen.add(own)
                stack.append((own, [*chain, f"{here} ({own})"]))
    return problems


def training_violations(root: Path) -> list[str]:
    """Direct imports of starmap_ros.ros or rclpy in ``root/training``."""
    problems = []
    for path in sorted((Path(root) / "training").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            for name in names:
                if _within(name, TRAINING_FORBIDDEN):
                    problems.append(f"{_rel(path, root)}:{node.lineno}: training must not import {name}")
                    break
    return problems


# --- tests ----------------------------------------------------------------------------------------------------


def test_import_contract_core_and_runtime_stay_free_of_ros_torch_and_the_shells():
    problems = contract_violations(REPO)
    assert not problems, "layer contract broken:\n" + "\n".join(problems)


def test_import_contract_training_does_not_import_ros():
    problems = training_violations(REPO)
    assert not problems, "\n".join(problems)


def test_import_contract_checks_every_core_and_runtime_file():
    files = PackageFiles(REPO)
    for module in ("starmap_ros.core.decode", "starmap_ros.runtime.session", "starmap_ros.starmap", PACKAGE):
        assert module in files.files, module
    session = {i.module for i in files.imports(files.files["starmap_ros.runtime.session"])}
    assert "onnxruntime" in session  # imported inside a function: found all the same
    viewpoint = {i.module for i in files.imports(files.files["starmap_ros.core.viewpoint"])}
    assert "starmap_ros.core.decode" in viewpoint  # ``from .decode import ...`` resolved


def _plant(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


CLEAN_TREE = {
    "starmap_ros/__init__.py": "def __getattr__(name):\n    from starmap_ros.starmap import StarMap\n",
    "starmap_ros/starmap.py": "from starmap_ros.runtime.pipeline import run\n",
    "starmap_ros/core/__init__.py": "",
    "starmap_ros/core/geometry.py": "import numpy as np\n",
    "starmap_ros/core/decode.py": "from .geometry import np\n",
    "starmap_ros/runtime/__init__.py": "",
    "starmap_ros/runtime/pipeline.py": "from starmap_ros.core import decode\n\ndef run():\n    import onnxruntime\n",
    "starmap_ros/ros/__init__.py": "",
    "starmap_ros/ros/node.py": "import rclpy\nfrom starmap_ros.runtime import pipeline\n",
    "training/__init__.py": "",
    "training/demo_bag.py": "from starmap_ros.bag.writer import bag_typestore\n",
}


def test_import_contract_checker_passes_a_clean_tree(tmp_path):
    root = _plant(tmp_path, CLEAN_TREE)
    assert contract_violations(root) == [] and training_violations(root) == []


def test_import_contract_checker_catches_planted_violations(tmp_path):
    tree = dict(CLEAN_TREE)
    tree["starmap_ros/core/geometry.py"] = "import numpy as np\n\n\ndef f():\n    import rclpy\n"  # in a function
    tree["starmap_ros/core/crop.py"] = "from ..runtime import pipeline\n"  # core -> runtime, relative
    tree["starmap_ros/runtime/session.py"] = "from starmap_ros import ros\nfrom sensor_msgs.msg import Image\n"
    tree["training/demo_bag.py"] = "from starmap_ros.ros.vision_msgs_types import vision_msgs_typestore\n"
    problems = contract_violations(_plant(tmp_path, tree))
    assert "starmap_ros/core/geometry.py:5: starmap_ros.core.geometry must not import rclpy" in problems
    # transitive: decode imports geometry, which imports rclpy; the message gives the chain
    assert any(p.startswith("starmap_ros/core/geometry.py:5: starmap_ros.core.decode must not import rclpy via "
                            "starmap_ros/core/decode.py:1") for p in problems), problems
    assert "starmap_ros/core/crop.py:1: starmap_ros.core.crop must not import starmap_ros.runtime.pipeline" \
        in problems
    assert "starmap_ros/runtime/session.py:1: starmap_ros.runtime.session must not import starmap_ros.ros" \
        in problems
    assert "starmap_ros/runtime/session.py:2: starmap_ros.runtime.session must not import sensor_msgs.msg" \
        in problems
    assert not any("starmap_ros/ros/" in p.split(":")[0] for p in problems)  # the shells may use ROS
    assert training_violations(tmp_path) == [
        "training/demo_bag.py:1: training must not import starmap_ros.ros.vision_msgs_types"]


def test_import_contract_checker_catches_core_onnxruntime_and_dynamic_imports(tmp_path):
    tree = dict(CLEAN_TREE)
    tree["starmap_ros/core/decode.py"] = "import importlib\n\n\ndef f():\n    return importlib.import_module('torch')\n"
    tree["starmap_ros/core/metrics.py"] = "import onnxruntime as ort\n"
    problems = contract_violations(_plant(tmp_path, tree))
    assert "starmap_ros/core/decode.py:5: starmap_ros.core.decode must not import torch" in problems
    assert "starmap_ros/core/metrics.py:1: starmap_ros.core.metrics must not import onnxruntime" in problems
    assert not any(p.startswith("starmap_ros/runtime/pipeline.py") for p in problems)  # runtime may use ORT
