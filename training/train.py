"""Train a StarMap Hourglass on a cached data set: ``python -m training.train --data DIR --out runs/NAME``.

The curriculum runs stage 1 (starmap), 2 (+ canview), 3 (+ depth); each stage's length is given in optimiser
steps (``--stage-steps``), in epochs (``--stage-epochs``) or as shares of a wall-clock budget
(``--time-budget-minutes`` with ``--stage-fractions``). Entering a stage zeroes the output rows of the newly
supervised channels. Written to ``--out``: ``config.json``, ``train_log.csv`` (loss terms per logging
interval), ``val_log.csv`` (validation loss, Acc@pi/6, MedErr), ``last.pt`` (periodic, and at the end),
``stage{1,2,3}.pt`` (each stage's end) and ``summary.json``.

``--resume`` continues a stopped run (weights, optimiser, step, stage). ``--init-from CKPT --start-stage 3``
starts a new run from a finished run's weights (fresh optimiser, step count and schedule), e.g. to train the
shipped model longer; its ``config.json`` records the parent checkpoint so the model card can add up the chain.

Under ``torchrun --nproc_per_node=K`` the model is wrapped in DistributedDataParallel (gloo on CPU, nccl on
CUDA), each rank reads its share through a DistributedSampler, and only rank 0 writes files.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler, Subset

from training.augment import AugmentConfig
from training.checkpoint import load_checkpoint, make_checkpoint, save_checkpoint, unwrap
from training.dataset import StarMapDataset
from training.engine import (
    TRAIN_LOG_COLUMNS,
    CsvLog,
    Precision,
    Progress,
    evaluate_loss,
    pick_device,
    train_one_epoch,
)
from training.hourglass import StackedHourglass
from training.losses import TERM_NAMES, LossConfig, new_channels, zero_output_channels
from training.presets import PRESETS, ModelConfig, get_preset
from training.records import read_records
from training.targets import TargetConfig

NUM_STAGES = 3
VAL_LOG_COLUMNS = (
    "step",
    "stage",
    *(f"val_{t}" for t in TERM_NAMES),
    "acc_pi6",
    "acc_pi18",
    "med_err_deg",
    "n_failed",
    "n",
    "elapsed_s",
)


def _triple(text: str, kind, name: str) -> tuple:
    try:
        values = tuple(kind(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: expected 3 comma-separated numbers, got {text!r}") from None
    if len(values) != NUM_STAGES or any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"{name}: expected 3 non-negative numbers (one per stage), got {text!r}")
    return values


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.train", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="data cache directory with train.jsonl, val.jsonl and images")
    p.add_argument("--out", required=True, help="run directory for logs and checkpoints (e.g. runs/cpu_small)")
    p.add_argument("--preset", default="cpu_small", choices=sorted(PRESETS), help="model preset")
    budget = p.add_mutually_exclusive_group(required=True)
    budget.add_argument(
        "--stage-steps",
        type=lambda s: _triple(s, int, "--stage-steps"),
        help="optimiser steps per stage, e.g. 2000,2000,6000",
    )
    budget.add_argument(
        "--stage-epochs",
        type=lambda s: _triple(s, float, "--stage-epochs"),
        help="epochs per stage, e.g. 2,2,6",
    )
    budget.add_argument(
        "--time-budget-minutes",
        type=float,
        help="wall-clock minutes for the whole curriculum, split by --stage-fractions",
    )
    p.add_argument(
        "--stage-fractions",
        type=lambda s: _triple(s, float, "--stage-fractions"),
        default=(0.2, 0.2, 0.6),
        help="shares of --time-budget-minutes per stage (default 0.2,0.2,0.6)",
    )
    p.add_argument("--batch-size", type=int, default=16, help="crops per optimiser step and process")
    p.add_argument("--lr", type=float, default=2.5e-4, help="RMSprop learning rate (paper: 2.5e-4)")
    p.add_argument(
        "--lr-drop-at",
        type=float,
        default=None,
        help="fraction of the last stage after which the learning rate is multiplied by "
        "--lr-drop-factor (default: never)",
    )
    p.add_argument("--lr-drop-factor", type=float, default=0.1, help="learning-rate multiplier of --lr-drop-at")
    p.add_argument("--starmap-weight", type=float, default=1.0, help="weight of the starmap loss term")
    p.add_argument("--canview-weight", type=float, default=1.0, help="weight of the canview loss term")
    p.add_argument("--sigma", type=float, default=None,
                   help="starmap Gaussian sigma in output-grid pixels (default: 1.75 at a 64 grid, scaled to the "
                        "preset's grid, e.g. 0.875 at 32)")
    p.add_argument("--depth-weight", type=float, default=1.0, help="weight of the depth loss term")
    p.add_argument("--no-augment", action="store_true", help="train without data augmentation")
    p.add_argument("--workers", type=int, default=2, help="data-loader worker processes per training process")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads per process (default: torch's)")
    p.add_argument("--device", default="auto", help="auto (CUDA if available), cpu, cuda or cuda:N")
    p.add_argument("--no-amp", action="store_true", help="disable mixed precision on CUDA")
    p.add_argument("--seed", type=int, default=0, help="seed of the weights, sampling and augmentation")
    p.add_argument("--resume", default=None, help="checkpoint to continue from (model, optimiser, step, stage)")
    p.add_argument(
        "--init-from",
        default=None,
        help="checkpoint whose weights start a new run (fresh optimiser and schedule; fine-tuning a finished run)",
    )
    p.add_argument(
        "--start-stage",
        type=int,
        default=1,
        choices=(1, 2, 3),
        help="curriculum stage a new run starts in (earlier stages are skipped, their channels kept; with --init-from)",
    )
    p.add_argument("--log-every", type=int, default=20, help="steps per train_log.csv row")
    p.add_argument("--val-every", type=int, default=500, help="steps between validations (0: only at stage ends)")
    p.add_argument("--val-samples", type=int, default=256, help="validation crops per validation")
    p.add_argument("--checkpoint-minutes", type=float, default=10.0, help="minutes between last.pt saves")
    p.add_argument("--no-progress", action="store_true", help="hide the tqdm progress bars")
    return p


@dataclass(frozen=True)
class Distributed:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup_distributed(device_request: str) -> tuple[Distributed, torch.device]:
    """Join the process group when launched by torchrun (RANK / WORLD_SIZE set); pick this rank's device."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return Distributed(), pick_device(device_request)
    d = Distributed(int(os.environ["RANK"]), world_size, int(os.environ.get("LOCAL_RANK", "0")))
    device = pick_device(device_request)
    if device.type == "cuda":
        device = torch.device("cuda", d.local_rank)
        torch.cuda.set_device(device)
    dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return d, device


class StageBudget:
    """Each stage's length in steps or in seconds; ``done`` tells whether the current stage has used it up."""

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

    def done(self, progress: Progress) -> bool:
        return self.fraction(progress) >= 1.0


def make_budget(args: argparse.Namespace, steps_per_epoch: int) -> StageBudget:
    if args.stage_steps is not None:
        return StageBudget(steps=args.stage_steps)
    if args.stage_epochs is not None:
        return StageBudget(steps=tuple(round(e * steps_per_epoch) for e in args.stage_epochs))
    if args.time_budget_minutes <= 0:
        raise ValueError(f"--time-budget-minutes must be positive, got {args.time_budget_minutes}")
    total = sum(args.stage_fractions)
    if total <= 0:
        raise ValueError("--stage-fractions must not all be zero")
    return StageBudget(seconds=tuple(60.0 * args.time_budget_minutes * f / total for f in args.stage_fractions))


def load_split(data: str, split: str) -> list:
    path = os.path.join(data, f"{split}.jsonl")
    if not os.path.isfile(path):
        raise ValueError(f"--data {data}: no {split}.jsonl; generate the cache with training.synthetic.generate")
    records = read_records(path)
    if not records:
        raise ValueError(f"{path} holds no records")
    return records


def target_sigma(sigma: float | None, output_size: int) -> float:
    """Heatmap Gaussian sigma in output-grid px: given, else 1.75 px at a 64 grid scaled to the grid size."""
    return float(sigma) if sigma is not None else 1.75 * output_size / 64.0


def build_loaders(args, config: ModelConfig, ddp: Distributed) -> tuple[DataLoader, DataLoader, Any]:
    target_config = TargetConfig(input_size=config.input_size, output_size=config.output_size,
                                 sigma=target_sigma(args.sigma, config.output_size))
    augment = None if args.no_augment else AugmentConfig()
    train_set = StarMapDataset(load_split(args.data, "train"), args.data, target_config, augment, seed=args.seed)
    val_records = load_split(args.data, "val")
    val_set = StarMapDataset(val_records, args.data, target_config, None, seed=args.seed)
    # A fixed random subset: cache files may be ordered by category, so the first N would not be representative.
    order = np.random.default_rng(args.seed).permutation(len(val_records))[: args.val_samples]
    val_set = Subset(val_set, sorted(order.tolist()))
    if ddp.enabled:
        sampler = DistributedSampler(train_set, ddp.world_size, ddp.rank, shuffle=True, seed=args.seed, drop_last=True)
    else:
        sampler = RandomSampler(train_set, generator=torch.Generator().manual_seed(args.seed))
    if len(train_set) // ddp.world_size < args.batch_size:
        raise ValueError(
            f"--batch-size {args.batch_size} exceeds the {len(train_set)} training samples per "
            f"process ({ddp.world_size} processes); lower it or generate more data"
        )
    # Workers are not persistent: each epoch's workers get a fresh copy of the dataset, so set_epoch (which
    # reseeds the augmentation) reaches them.
    common = dict(num_workers=args.workers, pin_memory=torch.cuda.is_available())
    train_loader = DataLoader(train_set, batch_size=args.batch_size, sampler=sampler, drop_last=True, **common)
    val_loader = DataLoader(val_set, batch_size=args.batch_size, shuffle=False, **common)
    return train_loader, val_loader, sampler


def set_epoch(loader: DataLoader, sampler, epoch: int) -> None:
    if hasattr(sampler, "set_epoch"):
        sampler.set_epoch(epoch)
    if hasattr(loader.dataset, "set_epoch"):
        loader.dataset.set_epoch(epoch)


class Trainer:
    """Runs the curriculum: the epoch loop, stage changes, validation, checkpoints and logs (rank 0 only)."""

    def __init__(self, args: argparse.Namespace, ddp: Distributed, device: torch.device):
        self.args, self.ddp = args, ddp
        self.config = get_preset(args.preset)
        self.loss_config = LossConfig(args.starmap_weight, args.canview_weight, args.depth_weight)
        self.precision = Precision(device, enabled=not args.no_amp)
        if device.type == "cuda":
            torch.backends.cudnn.benchmark = True  # fixed input size: let cuDNN pick the fastest kernels
        torch.manual_seed(args.seed)
        bare = StackedHourglass(self.config).to(device)
        self.device = device
        if ddp.enabled:
            ids = [device.index] if device.type == "cuda" else None
            self.model: torch.nn.Module = torch.nn.parallel.DistributedDataParallel(bare, device_ids=ids)
        else:
            self.model = bare
        self.optimizer = torch.optim.RMSprop(bare.parameters(), lr=args.lr)
        self.train_loader, self.val_loader, self.sampler = build_loaders(args, self.config, ddp)
        self.budget = make_budget(args, len(self.train_loader))
        self.progress = Progress()
        self.metrics: dict[str, Any] = {}
        self._fraction = 0.0
        self._validated_step = -1
        if args.resume:
            self._restore(args.resume)
        elif args.init_from:
            self._initialise(args.init_from)
            self.progress.stage = args.start_stage
        self.last_save = time.monotonic()
        self.train_log = self.val_log = None
        if ddp.is_main:
            os.makedirs(args.out, exist_ok=True)
            self.train_log = CsvLog(os.path.join(args.out, "train_log.csv"), TRAIN_LOG_COLUMNS)
            self.val_log = CsvLog(os.path.join(args.out, "val_log.csv"), VAL_LOG_COLUMNS)
            if args.resume:
                self.train_log.drop_rows_after(self.progress.step)
                self.val_log.drop_rows_after(self.progress.step)
            self._write_config()

    def _load_weights(self, path: str, flag: str) -> dict[str, Any]:
        """Load ``path`` (given as ``flag``) into the model after checking it was trained with this preset."""
        checkpoint = load_checkpoint(path)
        if ModelConfig.from_dict(checkpoint["model_config"]) != self.config:
            raise ValueError(
                f"{flag} {path}: its model config {checkpoint['model_config']} is not preset "
                f"{self.args.preset!r}; pass the preset it was trained with"
            )
        unwrap(self.model).load_state_dict(checkpoint["model"])
        return checkpoint

    def _restore(self, path: str) -> None:
        checkpoint = self._load_weights(path, "--resume")
        if checkpoint.get("optimizer"):
            self.optimizer.load_state_dict(checkpoint["optimizer"])
        self.progress = Progress.from_dict(checkpoint["progress"])
        self.metrics = dict(checkpoint.get("metrics", {}))
        if self.metrics.get("step") == self.progress.step:
            self._validated_step = self.progress.step  # the checkpoint's step was validated already

    def _initialise(self, path: str) -> None:
        """Weights only from ``path``: the run's optimiser, step counter and schedule start afresh."""
        self._load_weights(path, "--init-from")

    def train_config(self) -> dict[str, Any]:
        """The CLI arguments and run facts as plain JSON data (what checkpoints and model metadata carry)."""
        config = {**vars(self.args), "world_size": self.ddp.world_size, "torch": str(torch.__version__)}
        return json.loads(json.dumps(config, default=str))

    def _write_config(self) -> None:
        config = {
            "model": self.config.to_dict(),
            "loss": self.loss_config.to_dict(),
            "train": self.train_config(),
            "steps_per_epoch": len(self.train_loader),
            "budget": {"steps": self.budget.steps, "seconds": self.budget.seconds},
        }
        with open(os.path.join(self.args.out, "config.json"), "w", encoding="utf-8") as f:
            json.dump(config, f, indent=2, default=str)

    def save(self, name: str) -> None:
        if not self.ddp.is_main:
            return
        checkpoint = make_checkpoint(
            self.model,
            self.optimizer,
            self.progress.to_dict(),
            self.train_config(),
            self.loss_config.to_dict(),
            self.metrics,
        )
        save_checkpoint(os.path.join(self.args.out, name), checkpoint)

    def validate(self) -> None:
        """Validation loss and viewpoint figures on rank 0; the bare model, so no collective is involved."""
        if not self.ddp.is_main or self._validated_step == self.progress.step:
            return
        self._validated_step = self.progress.step
        bare = unwrap(self.model)
        figures = evaluate_loss(
            bare, self.val_loader, self.progress.stage, self.loss_config, self.precision, viewpoint_threshold=0.05
        )
        losses = {k: figures.pop(k) for k in TERM_NAMES}
        self.metrics = {**{f"val_{k}": v for k, v in losses.items()}, **figures, "step": self.progress.step}
        self.val_log.write(
            {
                "step": self.progress.step,
                "stage": self.progress.stage,
                "elapsed_s": self.progress.elapsed_s,
                **{k: v for k, v in self.metrics.items() if k in VAL_LOG_COLUMNS},
            }
        )

    def stage_fraction(self) -> float:
        """The used share of the current stage's budget; under DDP with a time budget, rank 0's value.

        Clocks differ between ranks, so rank 0's share is broadcast and every rank changes the learning rate,
        stops and changes stage at the same step. It is called the same number of times on every rank.
        """
        fraction = self.budget.fraction(self.progress)
        if self.ddp.enabled and self.budget.timed:
            value = torch.tensor([fraction], dtype=torch.float64, device=self.device)  # nccl needs CUDA tensors
            dist.broadcast(value, src=0)
            fraction = float(value.item())
        return fraction

    def after_step(self, progress: Progress) -> None:
        self._fraction = self.stage_fraction()
        lr = self.args.lr
        if self.args.lr_drop_at is not None and progress.stage == NUM_STAGES and self._fraction >= self.args.lr_drop_at:
            lr *= self.args.lr_drop_factor
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        if self.args.val_every > 0 and progress.step % self.args.val_every == 0:
            self.validate()
        if time.monotonic() - self.last_save >= 60.0 * self.args.checkpoint_minutes:
            self.save("last.pt")
            self.last_save = time.monotonic()

    def should_stop(self, progress: Progress) -> bool:
        return self._fraction >= 1.0

    def finish_stage(self) -> bool:
        """Validate and save the finished stage, then enter the next one with its new channels zeroed.

        Returns True when the finished stage was the last: the run stays in it, so resuming a finished run
        does nothing more than validate and save.
        """
        stage = self.progress.stage
        self.validate()
        self.save(f"stage{stage}.pt")
        if stage == NUM_STAGES:
            return True
        zero_output_channels(unwrap(self.model).heads, new_channels(stage, stage + 1))
        self.progress.stage = stage + 1
        self.progress.stage_step = 0
        self.progress.stage_elapsed_s = 0.0
        return False

    def run(self) -> dict[str, Any]:
        start = time.perf_counter()
        while True:
            if self.stage_fraction() >= 1.0:
                if self.finish_stage():
                    break
                continue
            set_epoch(self.train_loader, self.sampler, self.progress.epoch)
            train_one_epoch(
                self.model,
                self.train_loader,
                self.optimizer,
                self.loss_config,
                self.progress,
                self.precision,
                self.should_stop,
                self.after_step,
                self.train_log,
                self.args.log_every,
                show_progress=self.ddp.is_main and not self.args.no_progress,
            )
            self.progress.epoch += 1
        self.save("last.pt")
        summary = {
            "progress": self.progress.to_dict(),
            "metrics": self.metrics,
            "wall_time_s": time.perf_counter() - start,
            "world_size": self.ddp.world_size,
        }
        if self.ddp.is_main:
            with open(os.path.join(self.args.out, "summary.json"), "w", encoding="utf-8") as f:
                json.dump(summary, f, indent=2)
        return summary


def main(argv: list[str] | None = None) -> dict[str, Any]:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.command = shlex.join(["python", "-m", "training.train", *argv])  # recorded for the model card
    if args.batch_size < 1 or args.workers < 0 or args.log_every < 1:
        raise SystemExit("--batch-size and --log-every must be >= 1 and --workers >= 0")
    if args.resume and args.init_from:
        raise SystemExit("--resume continues a run, --init-from starts a new one from its weights: pass one")
    if args.start_stage > 1 and not args.init_from:
        raise SystemExit(f"--start-stage {args.start_stage} skips stages: pass --init-from with a trained checkpoint")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    ddp, device = setup_distributed(args.device)
    try:
        summary = Trainer(args, ddp, device).run()
    finally:
        if ddp.enabled:
            dist.destroy_process_group()
    if ddp.is_main:
        print(json.dumps({"out": args.out, **summary["metrics"], "wall_time_s": summary["wall_time_s"]}))
    return summary


if __name__ == "__main__":
    main()
