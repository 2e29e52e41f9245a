"""The node's parameter YAML for the bag tools: read it into ``NodeSettings``, write a tuned copy.

The file has the ``ros__parameters`` layout of ``config/starmap.yaml`` under a node key (``starmap_node``,
``/starmap_node``, ``/**/starmap_node`` or ``/**``). Parameters not in the file keep the node's defaults
(``node_params.PARAMETERS``); an unknown name is an error, as it would be for the node.
A tuned copy keeps the file's text (comments, order) and replaces only the values of the tuned keys.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import yaml

from starmap_ros.ros.parameters import PARAMETER_NAMES, PARAMETERS, SPECS, NodeSettings
from starmap_ros.runtime.package_files import DEFAULT_CONFIG, find_package_file

NODE_KEYS = ("starmap_node", "/starmap_node", "/**/starmap_node", "/**")


class ParamsError(ValueError):
    """A parameter file that cannot be used; the text names the file, the key and the fix."""


def default_params_path() -> Path | None:
    """The package's config/starmap.yaml (checkout or installed share), or None when not found."""
    return find_package_file(DEFAULT_CONFIG)


def _parameter_section(data, path: Path) -> dict:
    if not isinstance(data, dict):
        raise ParamsError(f"{path}: expected a mapping `starmap_node: ros__parameters: {{...}}`")
    for key in NODE_KEYS:
        section = data.get(key)
        if isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict):
            return section["ros__parameters"]
    raise ParamsError(f"{path}: no `ros__parameters` under any of {list(NODE_KEYS)} (found keys "
                      f"{list(data)}): use the layout of config/starmap.yaml")


def read_parameter_values(path) -> dict:
    """The ``ros__parameters`` mapping of a node parameter file (unknown names raise ParamsError)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError as error:
        raise ParamsError(f"parameter file {path} does not exist (pass --params config/starmap.yaml)"
                          ) from error
    except yaml.YAMLError as error:
        raise ParamsError(f"parameter file {path} is not valid YAML: {error}") from error
    values = _parameter_section(data, path)
    unknown = sorted(set(values) - set(PARAMETER_NAMES))
    if unknown:
        raise ParamsError(f"{path}: unknown parameter(s) {unknown}; known: {', '.join(PARAMETER_NAMES)}")
    return dict(values)


def load_settings(path=None, overrides: dict | None = None) -> NodeSettings:
    """NodeSettings from the defaults, then the file ``path`` (None = defaults only), then ``overrides``."""
    values = {spec.name: spec.default for spec in PARAMETERS}
    where = "defaults"
    if path is not None:
        values.update(read_parameter_values(path))
        where = str(path)
    values.update(overrides or {})
    try:
        return NodeSettings.from_values(values)
    except ValueError as error:
        raise ParamsError(f"parameters from {where}: {error}") from error


def settings_dict(settings: NodeSettings) -> dict:
    """All parameter values of ``settings`` as a plain dict (for summaries)."""
    return {name: getattr(settings, name) for name in PARAMETER_NAMES}


def format_value(name: str, value) -> str:
    """A parameter value as YAML text of the declared type (floats always with a decimal point, since the
    node rejects an integer for a double parameter)."""
    kind = type(SPECS[name].default)
    if kind is bool:
        return "true" if value else "false"
    if kind is int:
        return str(int(value))
    if kind is float:
        number = float(value)
        if not math.isfinite(number):
            raise ParamsError(f"{name} = {value} is not a finite number")
        text = repr(round(number, 10))
        return text if ("." in text or "e" in text) else text + ".0"
    return '"' + str(value).replace('"', '\\"') + '"'


def tuned_yaml_text(template_text: str, values: dict) -> str:
    """``template_text`` (a parameter file) with the values of the keys in ``values`` replaced in place;
    keys absent from the template are appended under ros__parameters. Comments are kept."""
    text = template_text
    missing = []
    for name, value in values.items():
        pattern = re.compile(rf"^(?P<indent>[ \t]+){re.escape(name)}:[ \t]*"
                             rf"(?P<value>\"[^\"]*\"|'[^']*'|[^#\n]*?)(?P<rest>[ \t]*(#.*)?)$", re.MULTILINE)
        line = f"{name}: {format_value(name, value)}"
        text, count = pattern.subn(lambda m, new=line: f"{m['indent']}{new}{m['rest']}", text, count=1)
        if count == 0:
            missing.append(name)
    if missing:
        indent = _parameter_indent(text)
        if not text.endswith("\n"):
            text += "\n"
        text += "".join(f"{indent}{name}: {format_value(name, values[name])}  # tuned by starmap-bag tune\n"
                        for name in missing)
    return text


def _parameter_indent(text: str) -> str:
    match = re.search(r"^([ \t]*)ros__parameters:", text, re.MULTILINE)
    return (match.group(1) if match else "  ") + "  "


def write_tuned_params(template_path, values: dict, out_path) -> Path:
    """Write the parameter file ``template_path`` with ``values`` replaced to ``out_path``, and check that
    it reads back with exactly those values."""
    template_path, out_path = Path(template_path), Path(out_path)
    text = tuned_yaml_text(template_path.read_text(encoding="utf-8"), values)
    out_path.write_text(text, encoding="utf-8")
    check = read_parameter_values(out_path)
    for name, value in values.items():
        got = check.get(name)
        if not (got == value or (isinstance(value, float) and isinstance(got, float)
                                 and math.isclose(got, value, rel_tol=1e-9, abs_tol=1e-12))):
            raise ParamsError(f"writing {out_path}: {name} reads back as {got!r}, expected {value!r}")
    return out_path
