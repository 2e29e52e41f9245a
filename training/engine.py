"""The training and evaluation loops: one epoch of optimiser steps, and the mean validation loss with a quick
viewpoint check through the runtime core (the same decode and solver the node runs).

Batches are dicts from ``training.dataset.StarMapDataset``: image (N, 3, S, S) normalised, target and mask
(N, 5, G, G), rotation (N, 3, 3) canonical -> view frame, index (N,). Everything here works on one process;
``training.train`` adds DistributedDataParallel around the model and passes a ``should_stop`` callback that
agrees across ranks.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from starmap_ros.core.geometry import rotation_error
from starmap_ros.core.metrics import rotation_metrics
from starmap_ros.core.viewpoint import estimate_rotation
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

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Progress:
        return cls(**{f.name: type(getattr(cls(), f.name))(d[f.name]) for f in fields(cls) if f.name in d})


class Precision:
    """Mixed precision on CUDA (bfloat16 where supported, else float16 with a gradient scaler); off on CPU."""

    def __init__(self, device: torch.device, enabled: bool = True):
        self.device = device
        self.enabled = bool(enabled) and device.type == "cuda"
        bf16 = self.enabled and torch.cuda.is_bf16_supported()
        self.dtype = torch.bfloat16 if bf16 else torch.float16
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


def pick_device(requested: str = "auto") -> torch.device:
    """``auto`` takes CUDA when available, else the CPU; an explicit CUDA request without CUDA is an error."""
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(requested)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {requested}: CUDA is not available on this machine; use --device cpu")
    return device


class CsvLog:
    """Appends rows of named values to a CSV file, writing the header when the file is new or empty."""

    def __init__(self, path: str, columns: Iterable[str]):
        self.path = path
        self.columns = list(columns)
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        if not os.path.exists(path) or os.path.getsize(path) == 0:
            with open(path, "w", newline="", encoding="utf-8") as f:
                csv.writer(f).writerow(self.columns)

    def drop_rows_after(self, step: int) -> None:
        """Remove rows whose ``step`` exceeds ``step`` (a resumed run rewrites what came after its checkpoint)."""
        with open(self.path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
        if not rows or "step" not in rows[0]:
            return
        column = rows[0].index("step")
        kept = [rows[0]] + [r for r in rows[1:] if r and int(float(r[column])) <= step]
        with open(self.path, "w", newline="", encoding="utf-8") as f:
            csv.writer(f).writerows(kept)

    def write(self, row: dict[str, Any]) -> None:
        unknown = set(row) - set(self.columns)
        if unknown:
            raise ValueError(f"CsvLog {self.path}: unknown columns {sorted(unknown)}")
        with open(self.path, "a", newline="", encoding="utf-8") as f:
            csv.writer(f).writerow([_format_cell(row.get(c, "")) for c in self.columns])


def _format_cell(value: Any) -> Any:
    return f"{value:.6g}" if isinstance(value, float) else value


TRAIN_LOG_COLUMNS = ("step", "stage", "epoch", "lr", *TERM_NAMES, "images_per_s", "elapsed_s")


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


class _IntervalMeter:
    """Means of the loss terms and the image rate over one logging interval."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.sums = dict.fromkeys(TERM_NAMES, 0.0)
        self.steps = 0
        self.images = 0
        self.start = time.perf_counter()

    def add(self, terms: dict[str, float], images: int) -> None:
        for name in TERM_NAMES:
            self.sums[name] += terms[name]
        self.steps += 1
        self.images += images

    def row(self) -> dict[str, float]:
        seconds = max(time.perf_counter() - self.start, 1e-9)
        means = {name: value / max(self.steps, 1) for name, value in self.sums.items()}
        return {**means, "images_per_s": self.images / seconds}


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
    with precision.autocast():
        outputs = model(batch["image"])
    terms = starmap_loss(outputs, batch["target"], batch["mask"], stage, loss_config)
    values = dict(zip(TERM_NAMES, torch.stack([terms[n].detach() for n in TERM_NAMES]).tolist()))
    check_finite(values, progress)
    precision.backward_and_step(terms["total"], optimizer)
    return values


def train_one_epoch(
    model: nn.Module,
    loader: Iterable[dict[str, Any]],
    optimizer: torch.optim.Optimizer,
    loss_config: LossConfig,
    progress: Progress,
    precision: Precision,
    should_stop: Callable[[Progress], bool],
    after_step: Callable[[Progress], None] | None = None,
    log: CsvLog | None = None,
    log_every: int = 20,
    show_progress: bool = True,
) -> bool:
    """Train on ``loader`` at ``progress.stage`` until it is exhausted or ``should_stop`` says so.

    ``progress`` is updated in place after every step; ``after_step`` (validation, checkpoints) runs after
    each step. Returns True when ``should_stop`` ended the epoch early.
    """
    model.train()
    meter = _IntervalMeter()
    bar = tqdm(
        loader,
        desc=f"stage {progress.stage} epoch {progress.epoch}",
        disable=not show_progress,
        leave=False,
        dynamic_ncols=True,
    )
    last = time.perf_counter()
    for batch in bar:
        batch = to_device(batch, precision.device)
        terms = train_step(model, batch, optimizer, progress.stage, loss_config, precision, progress)
        now = time.perf_counter()
        progress.step += 1
        progress.stage_step += 1
        progress.stage_elapsed_s += now - last
        progress.elapsed_s += now - last
        last = now
        meter.add(terms, int(batch["image"].shape[0]))
        if log is not None and progress.step % log_every == 0:
            lr = optimizer.param_groups[0]["lr"]
            log.write(
                {
                    "step": progress.step,
                    "stage": progress.stage,
                    "epoch": progress.epoch,
                    "lr": lr,
                    **meter.row(),
                    "elapsed_s": progress.elapsed_s,
                }
            )
            bar.set_postfix(total=f"{meter.row()['total']:.4g}")
            meter.reset()
        if after_step is not None:
            # Its time (validation, checkpoints) counts in the next step's share: budgets are wall-clock.
            after_step(progress)
        if should_stop(progress):
            return True
    return False


def _numpy(value: Any) -> np.ndarray:
    return value.detach().cpu().numpy() if torch.is_tensor(value) else np.asarray(value)


def batch_rotation_errors(
    outputs: torch.Tensor, batch: dict[str, Any], threshold: float = 0.05, method: str = "depth"
) -> list[float]:
    """Rotation errors (radians, NaN = no solution) of a batch's last-stack outputs (N, 5, G, G), decoded by
    ``starmap_ros`` without category information. Items with ``viewpoint_valid`` False are left out."""
    outputs = outputs.detach().float().cpu().numpy()
    rotations = _numpy(batch["rotation"]).astype(np.float64)
    valid = _numpy(batch["viewpoint_valid"]).astype(bool) if "viewpoint_valid" in batch else np.ones(len(outputs), bool)
    errors = []
    for output, rotation in zip(outputs[valid], rotations[valid]):
        estimate = estimate_rotation(output, threshold=threshold, method=method)
        errors.append(np.nan if estimate is None else rotation_error(estimate, rotation))
    return errors


@torch.no_grad()
def evaluate_loss(
    model: nn.Module,
    loader: Iterable[dict[str, Any]],
    stage: int,
    loss_config: LossConfig,
    precision: Precision,
    max_batches: int | None = None,
    viewpoint_threshold: float | None = None,
) -> dict[str, float]:
    """Mean loss terms over (up to ``max_batches`` of) ``loader``, model in eval mode.

    With ``viewpoint_threshold`` (the peak threshold, 0.05 in the paper) the same pass also decodes every
    output and adds ``starmap_ros.core.metrics.rotation_metrics`` (acc_pi6, med_err_deg, ...; depth solver).
    """
    was_training = model.training
    model.eval()
    sums = dict.fromkeys(TERM_NAMES, 0.0)
    batches = 0
    errors: list[float] = []
    for i, batch in enumerate(loader):
        if max_batches is not None and i >= max_batches:
            break
        batch = to_device(batch, precision.device)
        with precision.autocast():
            outputs = model(batch["image"])
        terms = starmap_loss(outputs, batch["target"], batch["mask"], stage, loss_config)
        for name in TERM_NAMES:
            sums[name] += float(terms[name])
        batches += 1
        if viewpoint_threshold is not None:
            errors += batch_rotation_errors(outputs[-1], batch, viewpoint_threshold)
    model.train(was_training)
    if batches == 0:
        raise ValueError("evaluate_loss: the loader yielded no batches; the validation split may be empty")
    result = {name: value / batches for name, value in sums.items()}
    if viewpoint_threshold is not None:
        result.update(rotation_metrics(np.asarray(errors, dtype=np.float64)))
    return result
