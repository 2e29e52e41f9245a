"""bfloat16 autocast on a CPU only where it reports AMX or AVX512-BF16 (mocked cpuinfo); which path ran is named."""

from __future__ import annotations

import pytest
import torch

from training.cpu_features import bf16_flags, read_cpu_flags
from training.step import Precision

AVX2_ONLY = frozenset({"fpu", "sse2", "avx", "avx2", "fma"})
SAPPHIRE = AVX2_ONLY | {"avx512f", "avx512_bf16", "amx_bf16", "amx_tile"}


def test_no_bf16_without_the_cpu_flags():
    precision = Precision(torch.device("cpu"), cpu_bf16="auto", read_flags=lambda: AVX2_ONLY)
    assert not precision.enabled and precision.path == "cpu float32"
    with precision.autocast():
        assert torch.nn.Linear(4, 4)(torch.randn(2, 4)).dtype == torch.float32


def test_bf16_with_amx_when_asked_and_never_when_off():
    precision = Precision(torch.device("cpu"), cpu_bf16="auto", read_flags=lambda: SAPPHIRE)
    assert precision.enabled and precision.dtype == torch.bfloat16
    assert precision.path == "cpu bfloat16 (amx_bf16+amx_tile+avx512_bf16)"
    with precision.autocast():
        assert torch.nn.Linear(4, 4)(torch.randn(2, 4)).dtype == torch.bfloat16
    assert not Precision(torch.device("cpu"), cpu_bf16="off", read_flags=lambda: SAPPHIRE).enabled
    assert not Precision(torch.device("cpu"), enabled=False, cpu_bf16="auto", read_flags=lambda: SAPPHIRE).enabled
    assert not Precision(torch.device("cpu")).enabled  # today's default: float32 on CPU


def test_bad_mode_is_named():
    with pytest.raises(ValueError, match="cpu_bf16"):
        Precision(torch.device("cpu"), cpu_bf16="yes")


def test_cpuinfo_reader(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512_bf16\n\nprocessor\t: 1\nflags\t: fpu\n")
    assert read_cpu_flags(str(info)) == {"fpu", "avx2", "avx512_bf16"}
    assert bf16_flags(lambda: read_cpu_flags(str(info))) == ("avx512_bf16",)
    assert read_cpu_flags(str(tmp_path / "missing")) == frozenset()
