"""One optimiser step and what it needs: where the run stands (``Progress``), mixed precision, the
non-finite-loss stop.

A batch is a dict from ``training.dataset.StarMapDataset``: image (N, 3, S, S) normalised, target and mask
(N, 5, G, G); the model returns one (N, 5, G, G) output per stack (``training.model``).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
from torch import nn

from training.cpu_features import bf16_flags, read_cpu_flags
from training.losses import TERM_NAMES, LossConfig, starmap_loss


class NonFiniteLossError(RuntimeError):
    """Raised when a loss term is NaN or infinite; the message names the step, stage and terms."""


@dataclass
class Progress:
    """Where a run stands: global optimiser step, curriculum stage and the stage's own step and seconds."""

    step: int = 0
    stage: int = 1
    stage_step: int = 0
    stage_elapsed_s: float = 0.0
    epoch: int = 0
    elapsed_s: float = 0.0

    def advance(self, seconds: float) -> None:
        """Count one optimiser step that took ``seconds`` of wall-clock time."""
        self.step += 1
        self.stage_step += 1
        self.stage_elapsed_s += seconds
        self.elapsed_s += seconds

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Progress:
        return cls(**{f.name: type(getattr(cls(), f.name))(d[f.name]) for f in fields(cls) if f.name in d})


CPU_BF16_MODES = ("auto", "off")


class Precision:
    """Mixed precision: on CUDA bfloat16 where supported, else float16 with a gradient scaler; on a CPU bfloat16
    autocast only with ``cpu_bf16="auto"`` and a CPU that reports AMX or AVX512-BF16
    (``training.cpu_features``), float32 otherwise. ``path`` names the one that runs (for the run's log).
    ``channels_last``: ``train_step`` passes the images in channels_last memory format (the model is converted
    by the caller: ``model.to(memory_format=torch.channels_last)``)."""

    def __init__(self, device: torch.device, enabled: bool = True, cpu_bf16: str = "off",
                 read_flags: Callable[[], frozenset[str]] = read_cpu_flags, channels_last: bool = False):
        self.channels_last = bool(channels_last)  # the step hands the model channels_last batches
        if cpu_bf16 not in CPU_BF16_MODES:
            raise ValueError(f"cpu_bf16 must be one of {CPU_BF16_MODES}, got {cpu_bf16!r}")
        self.device = device
        if device.type == "cuda":
            self.enabled = bool(enabled)
            bf16 = self.enabled and torch.cuda.is_bf16_supported()
            self.dtype = torch.bfloat16 if bf16 else torch.float16
            self.path = f"cuda {'bfloat16' if bf16 else 'float16'}" if self.enabled else "cuda float32"
        else:
            flags = bf16_flags(read_flags) if enabled and cpu_bf16 == "auto" else ()
            self.enabled, bf16, self.dtype = bool(flags), bool(flags), torch.bfloat16
            self.path = f"cpu bfloat16 ({'+'.join(flags)})" if flags else "cpu float32"
        self.scaler = torch.amp.GradScaler(device.type, enabled=self.enabled and not bf16)

    def autocast(self) -> contextlib.AbstractContextManager:
        if not self.enabled:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=self.dtype)

    def backward_and_step(self, loss: torch.Tensor, optimizer: torch.optim.Optimizer) -> None:
        optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.step(optimizer)
        self.scaler.update()


def to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


def check_finite(terms: dict[str, float], progress: Progress) -> None:
    bad = [name for name, value in terms.items() if not math.isfinite(value)]
    if bad:
        values = ", ".join(f"{name}={terms[name]}" for name in bad)
        raise NonFiniteLossError(
            f"non-finite loss at step {progress.step} (stage {progress.stage}): {values}; lower --lr, "
            "check the data for NaNs, or resume from the last checkpoint"
        )


def train_step(
    model: nn.Module,
    batch: dict[str, Any],
    optimizer: torch.optim.Optimizer,
    stage: int,
    loss_config: LossConfig,
    precision: Precision,
    progress: Progress,
) -> dict[str, float]:
    """One optimiser step on one batch; returns the loss terms as floats (raises on a non-finite one)."""
    image = batch["image"]
    if precision.channels_last:
        image = image.contiguous(memory_format=torch.channels_last)
    with precision.autocast():
        outputs = model(image)
    terms = starmap_loss(outputs, batch["target"], batch["mask"], stage, loss_config, batch.get("fold_order"))
    values = dict(zip(TERM_NAMES, torch.stack([terms[n].detach() for n in TERM_NAMES]).tolist()))
    check_finite(values, progress)
    precision.backward_and_step(terms["total"], optimizer)
    return values
