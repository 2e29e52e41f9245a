"""Child processes on a loopback-only DDS domain: the node (or any ROS program), its log, its memory, its stop.

``LoggedProcess`` runs a command with stdout + stderr going to a log file and can wait for a line of that log
(the node's ready line), sample the process's resident memory and stop it with a signal. ``NodeProcess`` is
the ``starmap_node`` case: ``python -m starmap_ros.ros.node --ros-args [--params-file F] ...`` in a
loopback-only environment (``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the package's Fast
DDS profile, ``ros.dds_env.dds_environment``). ``ros_process`` starts another Python module the same way (a test
publisher, ``bench.echo_node``). The other side, this process's participant, is ``node_driver.NodeDriver``.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from starmap_ros.ros.dds_env import dds_environment

NODE_NAME = "starmap_node"
NODE_MODULE = "starmap_ros.ros.node"
READY_TEXT = "starmap_node ready"


def write_params_file(path, values: dict, node_name: str = NODE_NAME) -> Path:
    """Write a params YAML for ``node_name`` holding ``values`` (write floats as Python floats); returns it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({f"/**/{node_name}": {"ros__parameters": dict(values)}}))
    return path


def resident_kib(pid: int) -> int | None:
    """Resident memory (VmRSS, KiB) of process ``pid`` from /proc, or None when it is gone."""
    try:
        text = Path(f"/proc/{int(pid)}/status").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return None


class LoggedProcess:
    """``command`` run with ``env`` (and ``cwd``), stdout + stderr to ``log_path``; ``ready_text`` is the log
    line ``wait_ready`` waits for."""

    def __init__(self, command, env: dict, log_path, cwd=None, ready_text: str = READY_TEXT):
        self.command = [str(part) for part in command]
        self.env = dict(env)
        self.log_path = Path(log_path)
        self.cwd = cwd
        self.ready_text = ready_text
        self.process: subprocess.Popen | None = None

    def start(self) -> LoggedProcess:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "w") as handle:
            self.process = subprocess.Popen(
                self.command, env=self.env, cwd=self.cwd, stdout=handle, stderr=subprocess.STDOUT
            )
        return self

    @property
    def pid(self) -> int:
        return self.process.pid

    def log_text(self) -> str:
        return self.log_path.read_text() if self.log_path.exists() else ""

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Wait for ``ready_text`` in the log; raises RuntimeError with the log when it exits or times out."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.ready_text in self.log_text():
                return
            if self.process.poll() is not None:
                raise RuntimeError(
                    f"{self.command[0]} exited with status {self.process.returncode}:\n{self.log_text()}"
                )
            time.sleep(0.1)
        raise RuntimeError(f"{' '.join(self.command)} not ready after {timeout} s:\n{self.log_text()}")

    def wait_exit(self, timeout: float = 60.0) -> int:
        """The exit status once the process ends by itself (subprocess.TimeoutExpired after ``timeout``)."""
        return self.process.wait(timeout=timeout)

    def rss_kib(self) -> int | None:
        return resident_kib(self.pid)

    def stop(self, sig=signal.SIGINT, timeout: float = 20.0) -> int | None:
        """Send ``sig`` and wait; returns the exit status, or None when it had to be killed."""
        if self.process is None:
            return None
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
                return None
        return self.process.returncode


class NodeProcess(LoggedProcess):
    """A starmap_node subprocess. params_file: its --params-file (None: none); log_path: stdout + stderr go
    there; ros_args: more ``--ros-args`` items (e.g. ["-p", "threads:=1", "-r", "image:=/camera/image"]);
    profile: use the Fast DDS profile."""

    def __init__(self, params_file, domain_id: int, log_path, ros_args=(), profile: bool = True, cwd=None):
        self.params_file = None if params_file is None else Path(params_file)
        params = [] if params_file is None else ["--params-file", str(self.params_file)]
        command = [sys.executable, "-m", NODE_MODULE, "--ros-args", *params, *ros_args]
        super().__init__(command, dds_environment(domain_id, profile=profile), log_path, cwd)


def ros_process(module: str, domain_id: int, log_path, args=(), cwd=None, ready_text: str = READY_TEXT,
                profile: bool = True) -> LoggedProcess:
    """``python -m <module> <args>`` on the loopback domain ``domain_id`` (not started yet)."""
    command = [sys.executable, "-m", module, *args]
    return LoggedProcess(command, dds_environment(domain_id, profile=profile), log_path, cwd, ready_text)


def stop_quietly(process: LoggedProcess | None, sig=signal.SIGINT) -> int | None:
    """``process.stop(sig)`` when a process was started, else None (for ``finally`` blocks)."""
    return None if process is None or process.process is None else process.stop(sig)
