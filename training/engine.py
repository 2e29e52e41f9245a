"""The training loops: one epoch of optimiser steps, the validation pass, and the curriculum that drives them.

``Curriculum.run`` goes through stage 1 (starmap), 2 (+ canview), 3 (+ depth), each as long as its
``StageBudget`` (optimiser steps or wall-clock seconds); entering a stage zeroes the output rows of the newly
supervised channels. Along the way it validates every ``val_every`` steps and at each stage's end, saves
``stage{k}.pt`` at each stage's end and ``last.pt`` every ``checkpoint_minutes`` and at the end, and drops the
learning rate late in the last stage. A non-finite loss stops the run (``training.step.NonFiniteLossError``).
``training.train`` builds everything a ``TrainingRun`` holds.

What is optimised and validated is the run's (``TrainingRun.step_fn`` and ``validate_fn``): StarMap's
``training.step.train_step`` and ``starmap_validation`` by default; the viewpoint-classifier baseline
(``training.train_classifier``) passes its own, with the same signatures, and runs the last stage only.

Batches are dicts from ``training.dataset.StarMapDataset``: image (N, 3, S, S) normalised, target and mask
(N, 5, G, G), rotation (N, 3, 3) canonical -> view frame, index (N,). Under DistributedDataParallel every rank
runs the same loop; only rank 0 validates and writes files, and stage changes follow rank 0's clock.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from starmap_ros.core.metrics import rotation_metrics
from training.checkpoint import make_checkpoint, save_checkpoint, unwrap
from training.distributed import Distributed, broadcast_from_main
from training.losses import TERM_NAMES, LossConfig, new_channels, starmap_loss, zero_output_channels
from training.recipe import lr_factor
from training.run_log import CsvLog
from training.step import Precision, Progress, to_device, train_step
from training.val_errors import batch_error_pairs, batch_rotation_errors  # noqa: F401  (this module's API)

NUM_STAGES = 3


class _IntervalMeter:
    """Means of the loss terms and the image rate over one logging interval."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.sums: dict[str, float] = {}  # the step's terms, in its order (TERM_NAMES for StarMap)
        self.steps = 0
        self.images = 0
        self.start = time.perf_counter()

    def add(self, terms: dict[str, float], images: int) -> None:
        for name, value in terms.items():
            self.sums[name] = self.sums.get(name, 0.0) + value
        self.steps += 1
        self.images += images

    def row(self) -> dict[str, float]:
        seconds = max(time.perf_counter() - self.start, 1e-9)
        means = {name: value / max(self.steps, 1) for name, value in self.sums.items()}
        return {**means, "images_per_s": self.images / seconds}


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
    step_fn: Callable[..., dict[str, float]] = train_step,
) -> bool:
    """Train on ``loader`` at ``progress.stage`` until it is exhausted or ``should_stop`` says so.

    ``progress`` is updated in place after every step; ``after_step`` (validation, checkpoints) runs after
    each step. ``step_fn`` is one optimiser step with ``training.step.train_step``'s signature, returning the
    loss terms as floats. Returns True when ``should_stop`` ended the epoch early.
    """
    model.train()
    meter = _IntervalMeter()
    bar = tqdm(loader, desc=f"stage {progress.stage} epoch {progress.epoch}", disable=not show_progress,
               leave=False, dynamic_ncols=True)
    last = time.perf_counter()
    for batch in bar:
        batch = to_device(batch, precision.device)
        terms = step_fn(model, batch, optimizer, progress.stage, loss_config, precision, progress)
        now = time.perf_counter()
        progress.advance(now - last)
        last = now
        meter.add(terms, int(batch["image"].shape[0]))
        if log is not None and progress.step % log_every == 0:
            row = meter.row()
            log.write({"step": progress.step, "stage": progress.stage, "epoch": progress.epoch,
                       "lr": optimizer.param_groups[0]["lr"], **row, "elapsed_s": progress.elapsed_s})
            bar.set_postfix(total=f"{row['total']:.4g}")
            meter.reset()
        if after_step is not None:
            # Its time (validation, checkpoints) counts in the next step's share: budgets are wall-clock.
            after_step(progress)
        if should_stop(progress):
            return True
    return False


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
    output and adds ``starmap_ros.core.metrics.rotation_metrics`` (acc_pi6, med_err_deg, ...; depth solver), and
    the same figures of the symmetry-aware errors prefixed ``sym_`` (sym_acc_pi6, sym_med_err_deg, ...).
    """
    was_training = model.training
    model.eval()
    sums = dict.fromkeys(TERM_NAMES, 0.0)
    batches = 0
    errors: list[float] = []
    aware: list[float] = []
    for i, batch in enumerate(loader):
        if max_batches is not None and i >= max_batches:
            break
        batch = to_device(batch, precision.device)
        with precision.autocast():
            outputs = model(batch["image"])
        terms = starmap_loss(outputs, batch["target"], batch["mask"], stage, loss_config, batch.get("fold_order"))
        for name in TERM_NAMES:
            sums[name] += float(terms[name])
        batches += 1
        if viewpoint_threshold is not None:
            plain, symmetric = batch_error_pairs(outputs[-1], batch, viewpoint_threshold)
            errors += plain.tolist()
            aware += symmetric.tolist()
    model.train(was_training)
    if batches == 0:
        raise ValueError("evaluate_loss: the loader yielded no batches; the validation split may be empty")
    result = {name: value / batches for name, value in sums.items()}
    if viewpoint_threshold is not None:
        result.update(rotation_metrics(np.asarray(errors, dtype=np.float64)))
        result.update({f"sym_{k}": v for k, v in rotation_metrics(np.asarray(aware, dtype=np.float64)).items()})
    return result


def starmap_validation(model: nn.Module, loader: Iterable[dict[str, Any]], stage: int, loss_config: LossConfig,
                       precision: Precision) -> dict[str, float]:
    """A StarMap run's validation figures: the loss terms prefixed ``val_`` and ``evaluate_loss``'s viewpoint
    figures at the paper's peak threshold 0.05."""
    figures = evaluate_loss(model, loader, stage, loss_config, precision, viewpoint_threshold=0.05)
    losses = {k: figures.pop(k) for k in TERM_NAMES}
    return {**{f"val_{k}": v for k, v in losses.items()}, **figures}


class StageBudget:
    """Each stage's length in steps or in seconds; ``fraction`` tells how much of the current one is used."""

    def __init__(self, steps: tuple[int, ...] | None = None, seconds: tuple[float, ...] | None = None):
        if (steps is None) == (seconds is None):
            raise ValueError("StageBudget needs exactly one of steps or seconds")
        self.steps, self.seconds = steps, seconds

    @property
    def timed(self) -> bool:
        return self.seconds is not None

    def fraction(self, progress: Progress) -> float:
        """How much of the current stage's budget is used, 0..1 (1 for an empty stage)."""
        i = progress.stage - 1
        if self.timed:
            return 1.0 if self.seconds[i] <= 0 else progress.stage_elapsed_s / self.seconds[i]
        return 1.0 if self.steps[i] <= 0 else progress.stage_step / self.steps[i]


@dataclass(frozen=True)
class LoopSettings:
    """The run's cadences and learning-rate schedule (``training.train``'s flags of the same names).

    ``lr_drop_at``: fraction of the last stage after which the rate is ``lr * lr_drop_factor`` (None: never);
    ``log_every``: steps per train_log row; ``val_every``: steps between validations (0: at stage ends only);
    ``checkpoint_minutes``: wall-clock minutes between ``last.pt`` saves.
    """

    lr: float
    lr_drop_at: float | None = None
    lr_drop_factor: float = 0.1
    log_every: int = 20
    val_every: int = 500
    checkpoint_minutes: float = 10.0
    show_progress: bool = True
    schedule: str = "step"
    warmup_steps: int = 0
    min_lr_factor: float = 0.01


@dataclass
class TrainingRun:
    """What the wiring builds and the curriculum drives. ``out``, ``train_log`` and ``val_log`` are None on
    ranks other than 0; ``train_config`` is what checkpoints carry as their ``train_config``."""

    model: nn.Module  # the bare network, or its DistributedDataParallel wrapper
    optimizer: torch.optim.Optimizer
    train_loader: Any
    val_loader: Any
    sampler: Any
    budget: StageBudget
    loss_config: LossConfig
    precision: Precision
    ddp: Distributed
    train_config: dict[str, Any]
    out: str | None
    train_log: CsvLog | None = None
    val_log: CsvLog | None = None
    progress: Progress = field(default_factory=Progress)
    metrics: dict[str, Any] = field(default_factory=dict)
    # One optimiser step and the validation figures (model, loader, stage, loss_config, precision) -> dict.
    step_fn: Callable[..., dict[str, float]] = train_step
    validate_fn: Callable[..., dict[str, Any]] = starmap_validation


def set_epoch(loader, sampler, epoch: int) -> None:
    """Reseed the sampler's shuffle and the dataset's augmentation stream for ``epoch``."""
    if hasattr(sampler, "set_epoch"):
        sampler.set_epoch(epoch)
    if hasattr(loader.dataset, "set_epoch"):
        loader.dataset.set_epoch(epoch)


class Curriculum:
    """Runs a ``TrainingRun`` through the stages: the epoch loop, stage changes, validation, checkpoints."""

    def __init__(self, run: TrainingRun, settings: LoopSettings):
        self.parts, self.settings = run, settings
        self._fraction = 0.0
        # A resumed checkpoint whose figures belong to its own step was validated there already.
        self._validated_step = run.progress.step if run.metrics.get("step") == run.progress.step else -1
        self.last_save = time.monotonic()

    def save(self, name: str) -> None:
        r = self.parts
        if not r.ddp.is_main:
            return
        checkpoint = make_checkpoint(r.model, r.optimizer, r.progress.to_dict(), r.train_config,
                                     r.loss_config.to_dict(), r.metrics)
        save_checkpoint(os.path.join(r.out, name), checkpoint)

    def validate(self) -> None:
        """Validation loss and viewpoint figures on rank 0; the bare model, so no collective is involved."""
        r = self.parts
        if not r.ddp.is_main or self._validated_step == r.progress.step:
            return
        self._validated_step = r.progress.step
        figures = r.validate_fn(unwrap(r.model), r.val_loader, r.progress.stage, r.loss_config, r.precision)
        r.metrics = {**figures, "step": r.progress.step}
        row = {k: v for k, v in r.metrics.items() if k in r.val_log.columns}
        r.val_log.write({"step": r.progress.step, "stage": r.progress.stage, "elapsed_s": r.progress.elapsed_s,
                         **row})

    def stage_fraction(self) -> float:
        """The used share of the current stage's budget; under DDP with a time budget, rank 0's value.

        Clocks differ between ranks, so rank 0's share is broadcast and every rank changes the learning rate,
        stops and changes stage at the same step. It is called the same number of times on every rank.
        """
        r = self.parts
        fraction = r.budget.fraction(r.progress)
        if r.budget.timed:
            fraction = broadcast_from_main(fraction, r.ddp, r.precision.device)
        return fraction

    def run_fraction(self, progress: Progress) -> float:
        """The used share of the whole budget (finished stages plus the current one's ``_fraction``)."""
        b = self.parts.budget
        sizes = b.seconds if b.timed else b.steps
        total = float(sum(sizes))
        done = sum(sizes[: progress.stage - 1]) + min(self._fraction, 1.0) * sizes[progress.stage - 1]
        return 1.0 if total <= 0 else done / total

    def learning_rate(self, progress: Progress) -> float:
        s = self.settings
        factor = lr_factor(s.schedule, s.warmup_steps, progress.step, self.run_fraction(progress), s.min_lr_factor)
        late = s.lr_drop_at is not None and progress.stage == NUM_STAGES and self._fraction >= s.lr_drop_at
        return s.lr * factor * (s.lr_drop_factor if late and s.schedule == "step" else 1.0)

    def apply_learning_rate(self, progress: Progress) -> None:
        lr = self.learning_rate(progress)
        for group in self.parts.optimizer.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)  # encoder stages keep their ratio (encoder.param_groups)

    def after_step(self, progress: Progress) -> None:
        self._fraction = self.stage_fraction()
        self.apply_learning_rate(progress)
        if self.settings.val_every > 0 and progress.step % self.settings.val_every == 0:
            self.validate()
        if time.monotonic() - self.last_save >= 60.0 * self.settings.checkpoint_minutes:
            self.save("last.pt")
            self.last_save = time.monotonic()

    def should_stop(self, progress: Progress) -> bool:
        return self._fraction >= 1.0

    def finish_stage(self) -> bool:
        """Validate and save the finished stage, then enter the next one with its new channels zeroed.

        Returns True when the finished stage was the last: the run stays in it, so resuming a finished run
        does nothing more than validate and save.
        """
        progress = self.parts.progress
        stage = progress.stage
        self.validate()
        self.save(f"stage{stage}.pt")
        if stage == NUM_STAGES:
            return True
        zero_output_channels(unwrap(self.parts.model).heads, new_channels(stage, stage + 1))
        progress.stage, progress.stage_step, progress.stage_elapsed_s = stage + 1, 0, 0.0
        return False

    def run(self) -> dict[str, Any]:
        """Train to the end of the last stage, save ``last.pt``; returns the summary (progress, metrics,
        wall_time_s, world_size)."""
        r, start = self.parts, time.perf_counter()
        self._fraction = self.stage_fraction()
        self.apply_learning_rate(r.progress)  # the warm-up's first step, a resumed run's current rate
        while True:
            if self.stage_fraction() >= 1.0:
                if self.finish_stage():
                    break
                continue
            set_epoch(r.train_loader, r.sampler, r.progress.epoch)
            train_one_epoch(r.model, r.train_loader, r.optimizer, r.loss_config, r.progress, r.precision,
                            self.should_stop, self.after_step, r.train_log, self.settings.log_every,
                            show_progress=r.ddp.is_main and self.settings.show_progress, step_fn=r.step_fn)
            r.progress.epoch += 1
        self.save("last.pt")
        return {"progress": r.progress.to_dict(), "metrics": r.metrics, "wall_time_s": time.perf_counter() - start,
                "world_size": r.ddp.world_size}
