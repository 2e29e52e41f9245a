"""Train a StarMap Hourglass on a cached data set: ``python -m training.train --data DIR --out runs/NAME``.

The curriculum runs stage 1 (starmap), 2 (+ canview), 3 (+ depth); each stage's length is given in optimiser
steps (``--stage-steps``), in epochs (``--stage-epochs``) or as shares of a wall-clock budget
(``--time-budget-minutes`` with ``--stage-fractions``). Entering a stage zeroes the output rows of the newly
supervised channels. Written to ``--out``: ``config.json``, ``data_manifest.json`` (a copy of the data's
``manifest.json``: the model card describes the training data from it after the data is gone),
``train_log.csv`` (loss terms per logging interval), ``val_log.csv`` (validation loss, Acc@pi/6, MedErr),
``last.pt`` (periodic, and at the end), ``stage{1,2,3}.pt`` (each stage's end) and ``summary.json``.

``--resume`` continues a stopped run (weights, optimiser, step, stage). ``--init-from CKPT --start-stage 3``
starts a new run from a finished run's weights (fresh optimiser, step count and schedule), e.g. to train the
shipped model longer; its ``config.json`` records the parent checkpoint so the model card can add up the chain.

Under ``torchrun --nproc_per_node=K`` the model is wrapped in DistributedDataParallel (gloo on CPU, nccl on
CUDA), each rank reads its share through a DistributedSampler, and only rank 0 writes files.

This module is the wiring (flags, data, model, optimiser, run directory, starting point); the loops, the
curriculum's stage changes and the checkpoint cadence are ``training.engine``'s.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import shutil
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler, Subset

from training.augment import AugmentConfig
from training.cache_memmap import ensure_memmap
from training.checkpoint import load_checkpoint
from training.dataset import StarMapDataset
from training.dense_targets import DenseConfig
from training.distributed import Distributed, setup_distributed, teardown_distributed, wrap_model
from training.encoder import Lite0Config, param_groups
from training.engine import NUM_STAGES, Curriculum, LoopSettings, StageBudget, TrainingRun
from training.losses import LossConfig
from training.model import ModelConfig, build_model, config_from_dict, freeze_bn_statistics
from training.presets import PRESETS, get_preset
from training.recipe import (
    add_logging_flags,
    add_process_flags,
    add_recipe_flags,
    check_recipe,
    make_optimizer,
    resolve_dense_targets,
)
from training.records import read_records
from training.run_log import TRAIN_LOG_COLUMNS, VAL_LOG_COLUMNS, CsvLog
from training.step import Precision, Progress
from training.targets import TargetConfig


def _triple(text: str, kind, name: str) -> tuple:
    try:
        values = tuple(kind(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: expected 3 comma-separated numbers, got {text!r}") from None
    if len(values) != NUM_STAGES or any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"{name}: expected 3 non-negative numbers (one per stage), got {text!r}")
    return values


def _add_budget_flags(p: argparse.ArgumentParser) -> None:
    """How long each curriculum stage runs: steps, epochs or shares of a wall-clock budget (one required)."""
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


def _add_start_flags(p: argparse.ArgumentParser) -> None:
    """Where a run starts: afresh, resumed (--resume), or from another run's weights (--init-from)."""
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.train", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="data cache directory with train.jsonl, val.jsonl and images")
    p.add_argument("--out", required=True, help="run directory for logs and checkpoints (e.g. runs/cpu_small)")
    p.add_argument("--preset", default="cpu_small", choices=sorted(PRESETS), help="model preset")
    _add_budget_flags(p)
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
    p.add_argument(
        "--encoder-lr-scale",
        type=float,
        default=None,
        help="learning-rate multiplier of the early pretrained-encoder stages (lite0_* presets only; default: the "
        "preset's early_lr_scale, 0.1); e.g. 1.0 trains the whole encoder at --lr",
    )
    p.add_argument("--starmap-weight", type=float, default=1.0, help="weight of the starmap loss term")
    p.add_argument("--canview-weight", type=float, default=1.0, help="weight of the canview loss term")
    p.add_argument("--sigma", type=float, default=None,
                   help="starmap Gaussian sigma in output-grid pixels (default: 1.75 at a 64 grid, scaled to the "
                        "preset's grid, e.g. 0.875 at 32)")
    p.add_argument("--depth-weight", type=float, default=1.0, help="weight of the depth loss term")
    add_process_flags(p)
    p.add_argument("--augment-seed", type=int, default=None,
                   help="seed of the training shuffle and augmentation only (default: --seed); a new value per "
                        "link of an --init-from chain gives it fresh augmented views, while the weights' seed and "
                        "the validation subset stay those of --seed")
    _add_start_flags(p)
    add_logging_flags(p, val_every_zero="stage ends")
    add_recipe_flags(p)
    return p


def make_budget(args: argparse.Namespace, steps_per_epoch: int) -> StageBudget:
    """Each stage's length; with ``--curriculum none`` the whole budget is stage 3's."""
    budget = _stage_budget(args, steps_per_epoch)
    if getattr(args, "curriculum", "stages") != "none":
        return budget
    if budget.timed:
        return StageBudget(seconds=(0.0, 0.0, float(sum(budget.seconds))))
    return StageBudget(steps=(0, 0, int(sum(budget.steps))))


def _stage_budget(args: argparse.Namespace, steps_per_epoch: int) -> StageBudget:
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


def train_data_seed(args: argparse.Namespace) -> int:
    """The seed of the training shuffle and augmentation: ``--augment-seed`` if given, else ``--seed``."""
    seed = getattr(args, "augment_seed", None)
    return int(args.seed if seed is None else seed)


def build_loaders(args, config: ModelConfig, ddp: Distributed) -> tuple[DataLoader, DataLoader, Any]:
    target_config = TargetConfig(input_size=config.input_size, output_size=config.output_size,
                                 sigma=target_sigma(args.sigma, config.output_size))
    augment = None if args.no_augment else AugmentConfig()
    options = dict(fold_symmetry=args.fold_symmetry,
                   dense=DenseConfig(args.keypoint_weight) if args.dense_targets else None)
    cache = (lambda split: ensure_memmap(args.data, split)) if args.image_cache == "memmap" else (lambda split: None)
    # Augmentation is a function of (seed, epoch, index) and every run counts epochs from 0, so links of a chain
    # with one seed would repeat the same augmented views; --augment-seed varies them without moving the val subset.
    data_seed = train_data_seed(args)
    train_set = StarMapDataset(load_split(args.data, "train"), args.data, target_config, augment, seed=data_seed,
                               image_cache=cache("train"), **options)
    val_records = load_split(args.data, "val")
    val_set = StarMapDataset(val_records, args.data, target_config, None, seed=args.seed, image_cache=cache("val"),
                             **options)
    # A fixed random subset: cache files may be ordered by category, so the first N would not be representative.
    order = np.random.default_rng(args.seed).permutation(len(val_records))[: args.val_samples]
    val_set = Subset(val_set, sorted(order.tolist()))
    if ddp.enabled:
        sampler = DistributedSampler(train_set, ddp.world_size, ddp.rank, shuffle=True, seed=data_seed, drop_last=True)
    else:
        sampler = RandomSampler(train_set, generator=torch.Generator().manual_seed(data_seed))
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


def load_weights(model: torch.nn.Module, path: str, flag: str, config: ModelConfig, preset: str) -> dict[str, Any]:
    """Load ``path`` (given as ``flag``) into ``model`` after checking it was trained with this preset. With
    ``--init-from`` a checkpoint of the same network at another crop size (input_size / output_size only) loads
    too: the networks are fully convolutional, so fine-tuning at a larger crop starts from its weights."""
    checkpoint = load_checkpoint(path)
    trained = config_from_dict(checkpoint["model_config"])
    if trained != config and not (flag == "--init-from" and same_but_size(trained, config)):
        raise ValueError(
            f"{flag} {path}: its model config {checkpoint['model_config']} is not preset "
            f"{preset!r}; pass the preset it was trained with"
        )
    if trained != config:
        print(f"{flag} {path}: trained at {trained.input_size} px, fine-tuning at {config.input_size} px "
              f"(preset {preset!r})", file=sys.stderr)
    model.load_state_dict(checkpoint["model"])
    return checkpoint


def same_but_size(a: ModelConfig, b: ModelConfig) -> bool:
    """Whether two model configs differ at most in ``input_size`` and ``output_size``."""
    return type(a) is type(b) and dataclasses.replace(a, input_size=b.input_size, output_size=b.output_size) == b


def starting_point(args, model, optimizer, config: ModelConfig) -> tuple[Progress, dict[str, Any]]:
    """Progress and last validation figures to start from; loads weights (and optimiser) where asked.

    ``--resume`` continues a run (weights, optimiser, step, stage); ``--init-from`` takes weights only, the
    run's optimiser, step counter and schedule start afresh in ``--start-stage``.
    """
    if args.resume:
        checkpoint = load_weights(model, args.resume, "--resume", config, args.preset)
        if checkpoint.get("optimizer"):
            optimizer.load_state_dict(checkpoint["optimizer"])
        return Progress.from_dict(checkpoint["progress"]), dict(checkpoint.get("metrics", {}))
    first = NUM_STAGES if args.curriculum == "none" else args.start_stage
    if args.init_from:
        load_weights(model, args.init_from, "--init-from", config, args.preset)
        return Progress(stage=first), {}
    return Progress(stage=first), {}


def train_config(args: argparse.Namespace, ddp: Distributed) -> dict[str, Any]:
    """The CLI arguments and run facts as plain JSON data (what checkpoints and model metadata carry)."""
    config = {**vars(args), "world_size": ddp.world_size, "torch": str(torch.__version__)}
    return json.loads(json.dumps(config, default=str))


def prepare_run_dir(args: argparse.Namespace, run: TrainingRun, config: ModelConfig,
                    train_columns=TRAIN_LOG_COLUMNS, val_columns=VAL_LOG_COLUMNS) -> None:
    """Rank 0: create ``--out``, open the CSV logs (a resumed run drops rows after its step), write config.json.
    The logs' columns are StarMap's unless given (``training.train_classifier`` logs its own loss terms)."""
    os.makedirs(args.out, exist_ok=True)
    run.train_log = CsvLog(os.path.join(args.out, "train_log.csv"), train_columns)
    run.val_log = CsvLog(os.path.join(args.out, "val_log.csv"), val_columns)
    if args.resume:
        run.train_log.drop_rows_after(run.progress.step)
        run.val_log.drop_rows_after(run.progress.step)
    facts = {
        "model": config.to_dict(),
        "loss": run.loss_config.to_dict(),
        "train": run.train_config,
        "steps_per_epoch": len(run.train_loader),
        "budget": {"steps": run.budget.steps, "seconds": run.budget.seconds},
        "precision": run.precision.path,
    }
    with open(os.path.join(args.out, "config.json"), "w", encoding="utf-8") as f:
        json.dump(facts, f, indent=2, default=str)
    manifest = os.path.join(args.data, "manifest.json")
    if os.path.isfile(manifest):
        shutil.copyfile(manifest, os.path.join(args.out, "data_manifest.json"))


def build_run(args: argparse.Namespace, ddp: Distributed, device: torch.device) -> TrainingRun:
    """The model (seeded by ``--seed``), optimiser, loaders, budget and starting point of a run."""
    config = get_preset(args.preset)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True  # fixed input size: let cuDNN pick the fastest kernels
    torch.manual_seed(args.seed)
    bare = build_model(config, weights_follow=bool(args.init_from or args.resume)).to(device)
    if args.freeze_bn:
        freeze_bn_statistics(bare)
    if args.channels_last:
        bare = bare.to(memory_format=torch.channels_last)
    model = wrap_model(bare, ddp, device)
    optimizer = make_optimizer(args, param_groups(bare, args.lr, args.encoder_lr_scale))
    train_loader, val_loader, sampler = build_loaders(args, config, ddp)
    progress, metrics = starting_point(args, bare, optimizer, config)
    run = TrainingRun(
        model=model,
        optimizer=optimizer,
        train_loader=train_loader,
        val_loader=val_loader,
        sampler=sampler,
        budget=make_budget(args, len(train_loader)),
        loss_config=LossConfig(args.starmap_weight, args.canview_weight, args.depth_weight),
        precision=Precision(device, enabled=not args.no_amp, cpu_bf16=args.cpu_bf16, channels_last=args.channels_last),
        ddp=ddp,
        train_config=train_config(args, ddp),
        out=args.out if ddp.is_main else None,
        progress=progress,
        metrics=metrics,
    )
    if ddp.is_main:
        prepare_run_dir(args, run, config)
        print(f"precision: {run.precision.path}", file=sys.stderr)
    return run


def loop_settings(args: argparse.Namespace) -> LoopSettings:
    return LoopSettings(lr=args.lr, lr_drop_at=args.lr_drop_at, lr_drop_factor=args.lr_drop_factor,
                        log_every=args.log_every, val_every=args.val_every,
                        checkpoint_minutes=args.checkpoint_minutes, show_progress=not args.no_progress,
                        schedule=args.schedule, warmup_steps=args.warmup_steps, min_lr_factor=args.min_lr_factor)


def check_arguments(args: argparse.Namespace) -> None:
    """Flag combinations argparse cannot check; SystemExit naming the flags."""
    if args.batch_size < 1 or args.workers < 0 or args.log_every < 1:
        raise SystemExit("--batch-size and --log-every must be >= 1 and --workers >= 0")
    check_recipe(args)
    if args.resume and args.init_from:
        raise SystemExit("--resume continues a run, --init-from starts a new one from its weights: pass one")
    if args.start_stage > 1 and not args.init_from:
        raise SystemExit(f"--start-stage {args.start_stage} skips stages: pass --init-from with a trained checkpoint")
    if args.encoder_lr_scale is not None:
        if not isinstance(get_preset(args.preset), Lite0Config):
            raise SystemExit(f"--encoder-lr-scale applies to presets with a pretrained encoder (lite0_*), "
                             f"not {args.preset!r}")
        if not args.encoder_lr_scale > 0:
            raise SystemExit(f"--encoder-lr-scale must be > 0, got {args.encoder_lr_scale}")


def execute(module: str, argv: list[str], args: argparse.Namespace, build: Callable[..., Any]) -> dict[str, Any]:
    """Run a checked training: record the command (for the model card), set the threads, run the curriculum on
    ``build(args, ddp, device)``'s TrainingRun (under torchrun too), write ``summary.json``; returns it."""
    args.command = shlex.join(["python", "-m", module, *argv])
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    ddp, device = setup_distributed(args.device)
    try:
        summary = Curriculum(build(args, ddp, device), loop_settings(args)).run()
    finally:
        teardown_distributed(ddp)
    if ddp.is_main:
        with open(os.path.join(args.out, "summary.json"), "w", encoding="utf-8") as f:
            json.dump(summary, f, indent=2)
        print(json.dumps({"out": args.out, **summary["metrics"], "wall_time_s": summary["wall_time_s"]}))
    return summary


def main(argv: list[str] | None = None) -> dict[str, Any]:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    check_arguments(args)
    records = load_split(args.data, "train")  # a missing split: ValueError naming the file, as the loaders raise
    mode, args.dense_targets = args.dense_targets, resolve_dense_targets(args.dense_targets, records, args.data)
    print(f"dense targets: {'on' if args.dense_targets else 'off'} (--dense-targets {mode})", file=sys.stderr)
    return execute("training.train", argv, args, build_run)


if __name__ == "__main__":
    main()
