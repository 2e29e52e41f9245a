"""The machine a benchmark ran on: CPU model, cores, ISA flags (/proc/cpuinfo), memory, load and versions."""

from __future__ import annotations

import os
import platform
import sys
from importlib import metadata
from pathlib import Path

#: The instruction-set flags that decide which kernels ONNX Runtime, oneDNN and MKL pick.
ISA_FLAGS = (
    "sse4_2",
    "avx",
    "avx2",
    "fma",
    "f16c",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
    "amx_int8",
    "amx_bf16",
)
#: Distribution names of the libraries whose versions are reported.
LIBRARIES = (
    "numpy",
    "scipy",
    "onnxruntime",
    "onnx",
    "torch",
    "opencv-python-headless",
    "rosbags",
    "ros-jazzy-rclpy",
)
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OMP_WAIT_POLICY")


def parse_cpuinfo(text: str) -> dict:
    """CPU model, logical CPUs, physical cores and the ``ISA_FLAGS`` present, from /proc/cpuinfo text.

    Physical cores are the distinct (physical id, core id) pairs; where the file lists neither (some virtual
    machines) the logical count is used.
    """
    model, flags, logical, cores = "unknown", set(), 0, set()
    physical = core = None
    for line in text.splitlines() + [""]:
        key, _, value = (part.strip() for part in line.partition(":"))
        if key == "processor":
            logical += 1
        elif key == "model name" and model == "unknown":
            model = value
        elif key == "flags" and not flags:
            flags = set(value.split())
        elif key == "physical id":
            physical = value
        elif key == "core id":
            core = value
        elif not key:  # a blank line ends one processor's block
            if core is not None:
                cores.add((physical, core))
            physical = core = None
    return {
        "model": model,
        "logical_cpus": logical,
        "physical_cores": len(cores) or logical,
        "isa_flags": [f for f in ISA_FLAGS if f in flags],
    }


def _read(path: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""


def memory_gib() -> float | None:
    """Total memory in GiB from /proc/meminfo (None where it cannot be read)."""
    for line in _read("/proc/meminfo").splitlines():
        if line.startswith("MemTotal:"):
            return round(int(line.split()[1]) / 2**20, 1)
    return None


def library_versions() -> dict[str, str]:
    """Installed versions of ``LIBRARIES`` ("not installed" for the missing ones)."""
    versions = {}
    for name in LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def describe_machine(threads: int) -> dict:
    """Everything the report says about the machine; ``threads`` is the thread count the suite used."""
    cpu = parse_cpuinfo(_read("/proc/cpuinfo"))
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count() or 0
    load = os.getloadavg() if hasattr(os, "getloadavg") else (None, None, None)
    return {
        "cpu": cpu,
        "usable_cpus": usable,
        "memory_gib": memory_gib(),
        "load_average_1_5_15": [round(v, 2) if v is not None else None for v in load],
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "libraries": library_versions(),
        "threads": int(threads),
        "thread_environment": {name: os.environ[name] for name in THREAD_VARIABLES if name in os.environ},
    }


def machine_lines(machine: dict) -> list[str]:
    """The machine description as Markdown bullet lines."""
    cpu = machine["cpu"]
    libs = ", ".join(f"{k} {v}" for k, v in machine["libraries"].items())
    load = machine["load_average_1_5_15"]
    return [
        f"- CPU: {cpu['model']}, {cpu['physical_cores']} physical cores, {cpu['logical_cpus']} logical CPUs "
        f"({machine['usable_cpus']} usable by this process), {machine['memory_gib']} GiB memory",
        f"- ISA flags: {' '.join(cpu['isa_flags']) or 'none of the listed'}",
        f"- Threads: {machine['threads']} (ONNX Runtime intra-op = torch.set_num_threads = matmul peak); "
        f"thread variables: {machine['thread_environment'] or 'none set'}",
        f"- Load average at start (1, 5, 15 min): {load[0]}, {load[1]}, {load[2]}",
        f"- Platform: {machine['platform']}, Python {machine['python']}",
        f"- Libraries: {libs}",
    ]
