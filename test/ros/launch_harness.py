"""A small launch interpreter for the tests: runs ``launch/starmap.launch.py`` where launch and launch_ros are
not installable (they are not on PyPI nor in Debian).

``stand_in_modules()`` puts stand-in ``launch``, ``launch.actions``, ``launch.conditions``,
``launch.substitutions`` and ``launch_ros.actions`` modules into ``sys.modules`` for the duration of a ``with``
block, only when the real packages are not importable. They implement exactly what the launch file uses:
``LaunchDescription``, ``DeclareLaunchArgument``, ``SetEnvironmentVariable``, ``IfCondition``,
``LaunchConfiguration`` and ``launch_ros.actions.Node``. ``plan_launch`` evaluates the file's
``generate_launch_description()`` with launch arguments (``name:=value`` as ``ros2 launch`` takes them),
resolves the substitutions and conditions in order and returns what would run: each Node's command line, built
as launch_ros builds it (``<executable> --ros-args -r __node:=NAME -r __ns:=/NS --params-file F -r from:=to``),
and the environment the actions set. ``launch_process`` turns a planned node into a ``LoggedProcess``.

Where the real packages are importable, ``real_launch_process`` runs the file with the real ``LaunchService``
instead (in a child process, as ``ros2 launch`` would).

The executable is found as launch_ros finds it, in ``<prefix>/lib/<package>/`` of the ``AMENT_PREFIX_PATH``
prefixes, then on ``PATH``.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import shutil
import sys
import types
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from starmap_ros.tools.node_process import LoggedProcess

TRUE_TEXT, FALSE_TEXT = ("true", "1"), ("false", "0")  # what launch's IfCondition accepts (any case)


# --- the stand-in classes -------------------------------------------------------------------------------------
class LaunchConfiguration:
    """The value of a launch argument (``default``: used when the argument was not declared or given)."""

    def __init__(self, variable_name, default=None):
        self.variable_name = str(variable_name)
        self.default = default

    def perform(self, context: LaunchContext) -> str:
        if self.variable_name in context.configurations:
            return context.configurations[self.variable_name]
        if self.default is not None:
            return perform(self.default, context)
        raise KeyError(f"launch configuration '{self.variable_name}' is not set and has no default")


class IfCondition:
    """True when its expression performs to 'true' or '1', False for 'false' or '0' (any case); else an
    error, as in launch."""

    def __init__(self, predicate_expression):
        self.predicate_expression = predicate_expression

    def evaluate(self, context: LaunchContext) -> bool:
        text = perform(self.predicate_expression, context).strip().lower()
        if text not in TRUE_TEXT + FALSE_TEXT:
            raise ValueError(f"IfCondition: '{text}' is not one of {TRUE_TEXT + FALSE_TEXT}")
        return text in TRUE_TEXT


class DeclareLaunchArgument:
    def __init__(self, name, default_value=None, description="", choices=None, condition=None):
        self.name, self.default_value, self.description = str(name), default_value, description
        self.choices, self.condition = choices, condition


class SetEnvironmentVariable:
    def __init__(self, name, value, condition=None):
        self.name, self.value, self.condition = name, value, condition


class Node:
    """launch_ros.actions.Node: the keywords the launch file passes (``output``, ``emulate_tty`` only shape
    the console output and are kept, not interpreted)."""

    def __init__(self, *, executable, package=None, name=None, namespace="", parameters=(), remappings=(),
                 arguments=(), output="log", emulate_tty=False, condition=None):
        self.executable, self.package, self.name, self.namespace = executable, package, name, namespace
        self.parameters, self.remappings, self.arguments = list(parameters), list(remappings), list(arguments)
        self.output, self.emulate_tty, self.condition = output, emulate_tty, condition


class LaunchDescription:
    def __init__(self, initial_entities=()):
        self.entities = list(initial_entities)


# --- evaluation -----------------------------------------------------------------------------------------------
@dataclass
class LaunchContext:
    configurations: dict[str, str]
    environment: dict[str, str]


@dataclass(frozen=True)
class PlannedNode:
    """A Node action resolved: its command line and the environment it starts with."""

    name: str
    namespace: str
    command: list[str]
    environment: dict[str, str] = field(repr=False)


@dataclass(frozen=True)
class LaunchPlan:
    arguments: dict[str, str]  # every declared argument's value
    environment: dict[str, str] = field(repr=False)
    nodes: list[PlannedNode] = field(default_factory=list)


def perform(value, context: LaunchContext) -> str:
    """A substitution, text, path or list of them, performed and joined (as launch does)."""
    if isinstance(value, (list, tuple)):
        return "".join(perform(v, context) for v in value)
    if hasattr(value, "perform"):
        return value.perform(context)
    return os.fspath(value) if isinstance(value, os.PathLike) else str(value)


def _applies(action, context: LaunchContext) -> bool:
    return action.condition is None or action.condition.evaluate(context)


def find_executable(package: str | None, executable: str, environment: dict) -> str:
    """``<prefix>/lib/<package>/<executable>`` for the first AMENT_PREFIX_PATH prefix that has it (as
    launch_ros), else the executable on PATH; FileNotFoundError naming both places."""
    prefixes = [p for p in environment.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in prefixes if package else []:
        candidate = Path(prefix) / "lib" / package / executable
        if os.access(candidate, os.X_OK):
            return str(candidate)
    found = shutil.which(executable, path=environment.get("PATH"))
    if found is None:
        raise FileNotFoundError(f"executable '{executable}' of package '{package}' is neither in lib/{package} "
                                f"of AMENT_PREFIX_PATH ({prefixes}) nor on PATH")
    return found


def _node_command(node: Node, context: LaunchContext) -> PlannedNode:
    name = perform(node.name, context) if node.name is not None else None
    namespace = "/" + perform(node.namespace, context).strip("/")
    command = [find_executable(node.package, perform(node.executable, context), context.environment)]
    command += [perform(a, context) for a in node.arguments]
    command.append("--ros-args")
    if name:
        command += ["-r", f"__node:={name}"]
    command += ["-r", f"__ns:={namespace}"]
    for parameters in node.parameters:
        if isinstance(parameters, dict):
            raise NotImplementedError("launch_harness: Node(parameters=[{...}]) dictionaries are not "
                                      "interpreted; the launch file passes parameter files only")
        command += ["--params-file", perform(parameters, context)]
    for source, target in node.remappings:
        command += ["-r", f"{perform(source, context)}:={perform(target, context)}"]
    return PlannedNode(name or "", namespace, command, dict(context.environment))


def interpret(description, arguments: dict[str, str], environment: dict[str, str]) -> LaunchPlan:
    """Run the actions of a stand-in LaunchDescription in order; ValueError for an undeclared or missing
    argument or a value outside an argument's choices."""
    context = LaunchContext({}, dict(environment))
    declared = {a.name for a in description.entities if isinstance(a, DeclareLaunchArgument)}
    unknown = sorted(set(arguments) - declared)
    if unknown:
        raise ValueError(f"launch arguments {unknown} are not declared by the launch file ({sorted(declared)})")
    nodes = []
    for action in description.entities:
        if not _applies(action, context):
            continue
        if isinstance(action, DeclareLaunchArgument):
            if action.name in arguments:
                value = arguments[action.name]
            elif action.default_value is not None:
                value = perform(action.default_value, context)
            else:
                raise ValueError(f"launch argument '{action.name}' has no default and was not given")
            if action.choices is not None and value not in action.choices:
                raise ValueError(f"launch argument '{action.name}' = '{value}' is not one of {action.choices}")
            context.configurations[action.name] = value
        elif isinstance(action, SetEnvironmentVariable):
            context.environment[perform(action.name, context)] = perform(action.value, context)
        elif isinstance(action, Node):
            nodes.append(_node_command(action, context))
        else:
            raise NotImplementedError(f"launch_harness: no stand-in for {type(action).__name__}")
    return LaunchPlan(dict(context.configurations), context.environment, nodes)


# --- modules ----------------------------------------------------------------------------------------------------
STAND_IN_MODULES = {
    "launch": {"LaunchDescription": LaunchDescription},
    "launch.actions": {"DeclareLaunchArgument": DeclareLaunchArgument,
                       "SetEnvironmentVariable": SetEnvironmentVariable},
    "launch.conditions": {"IfCondition": IfCondition},
    "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration},
    "launch_ros": {},
    "launch_ros.actions": {"Node": Node},
}


def real_launch_available() -> bool:
    """Whether the real launch and launch_ros import (a folder named ``launch`` on sys.path, such as the
    checkout's own, is a namespace package without LaunchDescription and does not count)."""
    try:
        launch = importlib.import_module("launch")
        importlib.import_module("launch_ros.actions")
    except ImportError:
        return False
    return hasattr(launch, "LaunchDescription")


@contextmanager
def stand_in_modules():
    """The stand-ins in sys.modules (only when the real packages are not importable), restored afterwards."""
    if real_launch_available():
        yield False
        return
    saved = {name: sys.modules.get(name) for name in STAND_IN_MODULES}
    try:
        for name, members in STAND_IN_MODULES.items():
            module = types.ModuleType(name, f"launch_harness stand-in for {name}")
            module.__dict__.update(members)
            sys.modules[name] = module
        sys.modules["launch"].actions = sys.modules["launch.actions"]
        sys.modules["launch_ros"].actions = sys.modules["launch_ros.actions"]
        yield True
    finally:
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module


def plan_launch(launch_file, arguments: dict[str, str] | None = None,
                environment: dict[str, str] | None = None) -> LaunchPlan:
    """Evaluate ``launch_file`` with the stand-ins and interpret it; ``environment``: the launch process's
    (default this process's). The file's ``get_package_share_directory`` reads this process's
    AMENT_PREFIX_PATH. RuntimeError where the real launch packages are installed (use
    ``real_launch_process``)."""
    with stand_in_modules() as standing_in:
        if not standing_in:
            raise RuntimeError("the real launch packages are installed: run the file with real_launch_process")
        spec = importlib.util.spec_from_file_location("starmap_launch_under_test", str(launch_file))
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        description = module.generate_launch_description()
    return interpret(description, dict(arguments or {}), dict(os.environ if environment is None else environment))


def launch_process(node: PlannedNode, log_path, cwd=None) -> LoggedProcess:
    """The planned node as a (not yet started) process with the launch's environment."""
    return LoggedProcess(node.command, node.environment, log_path, cwd)


REAL_LAUNCH_SCRIPT = """\
import sys
from launch import LaunchDescription, LaunchService
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
path, *pairs = sys.argv[1:]
arguments = [tuple(pair.split(':=', 1)) for pair in pairs]
service = LaunchService()
service.include_launch_description(LaunchDescription([
    IncludeLaunchDescription(PythonLaunchDescriptionSource(path), launch_arguments=arguments)]))
sys.exit(service.run())
"""


def real_launch_process(launch_file, arguments: dict[str, str], environment: dict[str, str], log_path,
                        cwd=None) -> LoggedProcess:
    """The launch file run by the real LaunchService in a child process (as ``ros2 launch`` would)."""
    command = [sys.executable, "-c", REAL_LAUNCH_SCRIPT, str(launch_file),
               *(f"{k}:={v}" for k, v in arguments.items())]
    return LoggedProcess(command, environment, log_path, cwd)
