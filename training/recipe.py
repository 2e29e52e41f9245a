"""Training-recipe levers of ``python -m training.train`` (issue 13), off by default but for dense targets.

- ``--curriculum none``: all three heads from step 0 (the whole budget goes to stage 3; no channel is zeroed);
- ``--optimizer adamw`` (with ``--weight-decay``) beside the paper's RMSprop;
- ``--warmup-steps N``: the learning rate ramps linearly from 0 over the first N optimiser steps;
- ``--schedule cosine``: cosine decay from ``--lr`` to ``--lr * --min-lr-factor`` over the whole run's budget
  (instead of the ``--lr-drop-at`` step);
- ``--channels-last``: the model and the batches in channels_last memory format;
- ``--cpu-bf16 auto``: bfloat16 autocast on a CPU that reports AMX or AVX512-BF16 (``training.cpu_features``);
- ``--fold-symmetry``: symmetry-folded labels (``training.symmetry_targets``, ``training.losses``);
- ``--dense-targets [auto|on|off]``: CanView and depth on every visible surface cell (``training.dense_targets``;
  a cache made with ``training.synthetic.generate --dense``), keypoint cells weighted ``--keypoint-weight``. The
  one lever on by default (``auto``: on when every train record has its depth image), since it won the
  equal-budget ablation (docs/ablation.md: Acc@pi/6 0.236 against 0.126 in 25 minutes on lite0_128);
- ``--image-cache memmap``: pre-decoded uint8 images (``training.cache_memmap``, built on first use).
The CanView weight is ``--canview-weight`` (``training.losses.LossConfig``).
"""

from __future__ import annotations

import argparse
import math

import torch

from training.step import CPU_BF16_MODES

OPTIMIZERS = ("rmsprop", "adamw")
DENSE_MODES = ("auto", "on", "off")
SCHEDULES = ("step", "cosine")


def add_process_flags(p: argparse.ArgumentParser) -> None:
    """The flags of where and how a training process runs (workers, threads, device, seed), shared by
    training.train and training.train_classifier."""
    p.add_argument("--no-augment", action="store_true", help="train without data augmentation")
    p.add_argument("--workers", type=int, default=2, help="data-loader worker processes per training process")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads per process (default: torch's)")
    p.add_argument("--device", default="auto", help="auto (CUDA if available), cpu, cuda or cuda:N")
    p.add_argument("--no-amp", action="store_true", help="disable mixed precision on CUDA")
    p.add_argument("--seed", type=int, default=0, help="seed of the weights, sampling and augmentation")


def add_logging_flags(p: argparse.ArgumentParser, val_every_zero: str) -> None:
    """Logging, validation and checkpoint cadence flags; ``val_every_zero`` says when --val-every 0 validates."""
    p.add_argument("--log-every", type=int, default=20, help="steps per train_log.csv row")
    p.add_argument("--val-every", type=int, default=500,
                   help=f"steps between validations (0: only at {val_every_zero})")
    p.add_argument("--val-samples", type=int, default=256, help="validation crops per validation")
    p.add_argument("--checkpoint-minutes", type=float, default=10.0, help="minutes between last.pt saves")
    p.add_argument("--no-progress", action="store_true", help="hide the tqdm progress bars")


def add_recipe_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--curriculum", choices=("stages", "none"), default="stages",
                   help="stages: starmap, +canview, +depth (the paper); none: all three heads from step 0")
    p.add_argument("--optimizer", choices=OPTIMIZERS, default="rmsprop", help="optimiser (default rmsprop)")
    p.add_argument("--weight-decay", type=float, default=0.01, help="AdamW decoupled weight decay")
    p.add_argument("--warmup-steps", type=int, default=0, help="linear learning-rate warm-up steps (0: none)")
    p.add_argument("--schedule", choices=SCHEDULES, default="step",
                   help="step: --lr-drop-at; cosine: cosine decay over the whole budget to --min-lr-factor x --lr")
    p.add_argument("--min-lr-factor", type=float, default=0.01, help="cosine schedule's final --lr multiplier")
    p.add_argument("--channels-last", action="store_true", help="model and batches in channels_last format")
    p.add_argument("--freeze-bn", action="store_true",
                   help="BatchNorm layers normalise with their running statistics in training too (their affine "
                        "parameters still train): a checkpoint rebuilt by training.onnx_import then trains from "
                        "exactly the exported function")
    p.add_argument("--cpu-bf16", choices=CPU_BF16_MODES, default="off",
                   help="auto: bfloat16 autocast where the CPU reports AMX or AVX512-BF16 (float32 elsewhere)")
    p.add_argument("--fold-symmetry", action="store_true",
                   help="fold symmetric views' labels (continuous: front to the camera; k-fold: min loss)")
    p.add_argument("--dense-targets", nargs="?", const="on", default="auto", choices=DENSE_MODES,
                   help="canview/depth targets on every visible surface cell: on (the flag alone; needs a cache "
                        "from generate --dense), off (keypoint cells only) or auto (default: on when every train "
                        "record has a depth image, else off)")
    p.add_argument("--keypoint-weight", type=float, default=4.0, help="with --dense-targets: keypoint cell weight")
    p.add_argument("--image-cache", choices=("off", "memmap"), default="off",
                   help="memmap: read pre-decoded uint8 images (training.cache_memmap, built when missing)")


def check_recipe(args: argparse.Namespace) -> None:
    if args.warmup_steps < 0 or not args.weight_decay >= 0 or not 0 < args.min_lr_factor <= 1:
        raise SystemExit("--warmup-steps and --weight-decay must be >= 0, --min-lr-factor in (0, 1]")
    if args.curriculum == "none" and (args.resume is None and args.start_stage != 1):
        raise SystemExit("--curriculum none trains all heads from step 0: leave --start-stage out")


def resolve_dense_targets(mode: str, records, data: str) -> bool:
    """Whether a run uses dense targets: ``--dense-targets`` mode against the train records (``auto``: only when
    every record names its depth image). ``on`` without them is a SystemExit naming the fix."""
    missing = sum(not r.extra.get("depth_image") for r in records)
    if mode == "on" and missing:
        raise SystemExit(f"--dense-targets on: {missing} of {len(records)} train records in {data} have no depth "
                         "image; regenerate the cache with python -m training.synthetic.generate --dense, or pass "
                         "--dense-targets off")
    return mode == "on" or (mode == "auto" and missing == 0)


def make_optimizer(args: argparse.Namespace, params) -> torch.optim.Optimizer:
    """RMSprop (the paper's) or AdamW over ``params`` (a module's parameters or param groups) at ``--lr``."""
    if args.optimizer == "adamw":
        return torch.optim.AdamW(params, lr=args.lr, weight_decay=args.weight_decay)
    return torch.optim.RMSprop(params, lr=args.lr)


def lr_factor(schedule: str, warmup_steps: int, step: int, run_fraction: float, min_factor: float = 0.01) -> float:
    """Multiplier of the base learning rate at optimiser ``step`` with ``run_fraction`` (0..1) of the whole
    budget used: the linear warm-up times 1 ("step"; its drop is the engine's) or the cosine decay."""
    warm = min(1.0, (step + 1) / warmup_steps) if warmup_steps > 0 else 1.0
    if schedule == "cosine":
        f = min(max(run_fraction, 0.0), 1.0)
        return warm * (min_factor + (1.0 - min_factor) * 0.5 * (1.0 + math.cos(math.pi * f)))
    return warm
