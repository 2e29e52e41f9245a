"""Which CPU instructions make bfloat16 worth it: AMX tiles or AVX512-BF16, read from ``/proc/cpuinfo``.

bfloat16 autocast on a CPU without them runs the convolutions through emulation, 10-20x slower than float32
(issue 13), so the training step uses it only where the flags are present (``training.step.Precision``).
"""

from __future__ import annotations

from collections.abc import Callable

CPUINFO = "/proc/cpuinfo"
BF16_FLAGS = ("amx_bf16", "amx_tile", "avx512_bf16")  # any one of them: native bfloat16 matrix maths


def read_cpu_flags(path: str = CPUINFO) -> frozenset[str]:
    """The first processor's ``flags`` line of ``path`` as a set; empty when the file is missing (not Linux)."""
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("flags", "Features"):
                    return frozenset(value.split())
    except OSError:
        pass
    return frozenset()


def bf16_flags(read_flags: Callable[[], frozenset[str]] = read_cpu_flags) -> tuple[str, ...]:
    """The bfloat16 flags this CPU reports (``BF16_FLAGS`` order); empty: keep float32 on this CPU."""
    flags = read_flags()
    return tuple(f for f in BF16_FLAGS if f in flags)
