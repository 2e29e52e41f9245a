"""starmap_ros uses rclpy's public API only (checked on the parsed files, nothing imported).

Private API changes without notice between rclpy releases. Fails when a file of the package
- imports from ``rclpy.impl`` or any rclpy module or name starting with ``_`` (``rclpy._rclpy_pybind11``,
  ``from rclpy.node import _x``), or reaches one as an attribute (``rclpy.impl...``, ``rclpy._x``);
- reads or sets, inside a subclass of an rclpy class, one of rclpy Node's private attributes
  (``self._parameter_overrides``, also through ``getattr(self, "_...")``): that is private API too, and
  setting one by accident would break the Node underneath.
"""

from __future__ import annotations

import ast
from pathlib import Path

import rclpy.node

PACKAGE_DIR = Path(__file__).resolve().parents[2] / "starmap_ros"


def _private(name: str) -> bool:
    return any(part.startswith("_") or part == "impl" for part in name.split("."))


def rclpy_node_private_names() -> set[str]:
    """``_name`` attributes and methods that rclpy's Node class defines (name-mangled ``__x`` left out)."""
    tree = ast.parse(Path(rclpy.node.__file__).read_text(encoding="utf-8"))
    (node_class,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Node"]
    names = set()
    for item in ast.walk(node_class):
        if isinstance(item, ast.FunctionDef):
            names.add(item.name)
        elif isinstance(item, ast.Attribute) and isinstance(item.value, ast.Name) and item.value.id == "self":
            names.add(item.attr)
    return {n for n in names if n.startswith("_") and not n.startswith("__")}


def _attribute_root(node: ast.Attribute) -> tuple[str | None, list[str]]:
    chain = []
    while isinstance(node, ast.Attribute):
        chain.append(node.attr)
        node = node.value
    return (node.id if isinstance(node, ast.Name) else None), chain[::-1]


def _rclpy_aliases(tree) -> tuple[set[str], set[str]]:
    """(names bound to rclpy modules, names bound to anything imported from rclpy)."""
    modules, imported = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "rclpy":
                    modules.add(alias.asname or alias.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "rclpy":
            imported.update(alias.asname or alias.name for alias in node.names)
    return modules, imported


def private_uses(source: str, node_private: set[str]) -> list[str]:
    """Descriptions of the private rclpy uses in ``source`` (see the module docstring)."""
    tree = ast.parse(source)
    found = []
    modules, imported = _rclpy_aliases(tree)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [f"line {node.lineno}: import {a.name}" for a in node.names
                      if a.name.split(".")[0] == "rclpy" and _private(a.name)]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "rclpy":
            found += [f"line {node.lineno}: from {node.module} import {a.name}" for a in node.names
                      if _private(node.module) or a.name.startswith("_")]
        elif isinstance(node, ast.Attribute):
            root, chain = _attribute_root(node)
            if root in modules | imported and _private(".".join(chain)) and node is _outermost(tree, node):
                found.append(f"line {node.lineno}: {root}.{'.'.join(chain)}")
        elif isinstance(node, ast.ClassDef) and any(isinstance(b, ast.Name) and b.id in imported
                                                    for b in node.bases):
            found += _node_private_attributes(node, node_private)
    return found


def _outermost(tree, target: ast.Attribute) -> ast.Attribute:
    # report a chain once, by its outermost attribute
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.value is target:
            return _outermost(tree, node)
    return target


def _node_private_attributes(class_node: ast.ClassDef, node_private: set[str]) -> list[str]:
    found = []
    for node in ast.walk(class_node):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "self" \
                and node.attr in node_private:
            found.append(f"line {node.lineno}: self.{node.attr} (rclpy Node private) in {class_node.name}")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                and node.func.id in ("getattr", "setattr", "hasattr") and len(node.args) >= 2 \
                and isinstance(node.args[1], ast.Constant) and node.args[1].value in node_private:
            found.append(f"line {node.lineno}: {node.func.id}(..., {node.args[1].value!r}) in {class_node.name}")
    return found


def test_the_checker_finds_private_uses():
    private = rclpy_node_private_names()
    assert {"_parameter_overrides", "_clock", "_parameters"} <= private
    bad = ("from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy\n"
           "import rclpy\nfrom rclpy.node import Node\nfrom rclpy.qos import _hidden\n"
           "x = rclpy._rclpy_pybind11.RCLError\n"
           "class N(Node):\n    def f(self):\n        return getattr(self, '_parameter_overrides', {})\n"
           "    def g(self):\n        self._clock = None\n")
    found = private_uses(bad, private)
    assert len(found) == 5, found
    good = ("import rclpy\nfrom rclpy.node import Node\nclass N(Node):\n    def f(self):\n"
            "        self._settings = rclpy.utilities.remove_ros_args([])\n")
    assert private_uses(good, private) == []


def test_starmap_ros_uses_public_rclpy_api_only():
    private = rclpy_node_private_names()
    problems = []
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        problems += [f"{path.relative_to(PACKAGE_DIR.parent)} {use}"
                     for use in private_uses(path.read_text(encoding="utf-8"), private)]
    assert not problems, "private rclpy API used (use the public equivalent):\n" + "\n".join(problems)
