"""Train the direct viewpoint classifier baseline: ``python -m training.train_classifier --data DIR --out RUN``.

The network is ``training.viewpoint_classifier.ViewpointClassifier`` (the ``lite0_128`` preset's ImageNet Lite0
encoder, bins and offsets for azimuth, elevation and in-plane theta). Everything else is StarMap's training: the
same data set and augmentation (``training.train.build_loaders``: crops, perspective labels, ``--fold-symmetry``),
optimiser and schedule flags (``training.recipe``), early-encoder learning-rate scale, run directory and
checkpoints (``training.train.prepare_run_dir``, ``training.checkpoint``), and the same loop
(``training.engine.Curriculum``), run as its last stage only (there are no StarMap channels to phase in) with
this module's optimiser step and validation. The budget is ``--steps``, ``--epochs`` or ``--time-budget-minutes``.

Written to ``--out``: ``config.json``, ``train_log.csv`` (the loss terms of
``training.viewpoint_classifier.TERM_NAMES``), ``val_log.csv`` (validation loss, plain and symmetry-aware
Acc@pi/6, Acc@pi/18, MedErr on the crops' own view frames), ``last.pt`` (periodic and at the end), ``stage3.pt``
and ``summary.json``. ``--resume`` continues a run; ``--init-from`` starts a new one from a classifier checkpoint's
weights (fresh optimiser and schedule). Score a checkpoint with ``python -m training.evaluate_classifier``.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np
import torch
from torch import nn

from starmap_ros.core.metrics import rotation_metrics
from starmap_ros.core.symmetry import Symmetry, paired_errors
from training.checkpoint import load_checkpoint
from training.distributed import Distributed, wrap_model
from training.engine import NUM_STAGES, StageBudget, TrainingRun
from training.model import config_from_dict, freeze_bn_statistics
from training.recipe import add_logging_flags, add_process_flags, add_recipe_flags, check_recipe, make_optimizer
from training.step import Precision, Progress, check_finite, to_device
from training.train import build_loaders, execute, prepare_run_dir, train_config
from training.viewpoint_classifier import (
    TERM_NAMES,
    ClassifierConfig,
    ClassifierLossConfig,
    ViewpointClassifier,
    classifier_loss,
    classifier_param_groups,
    classifier_targets,
    decode_rotations,
)

TRAIN_COLUMNS = ("step", "stage", "epoch", "lr", *TERM_NAMES, "images_per_s", "elapsed_s")
VAL_COLUMNS = (
    "step",
    "stage",
    *(f"val_{t}" for t in TERM_NAMES),
    "acc_pi6",
    "acc_pi18",
    "med_err_deg",
    "sym_acc_pi6",
    "sym_acc_pi18",
    "sym_med_err_deg",
    "n_failed",
    "n",
    "elapsed_s",
)


def _add_model_flags(p: argparse.ArgumentParser) -> None:
    defaults = ClassifierConfig()
    p.add_argument("--input-size", type=int, default=defaults.input_size, help="crop side in px (multiple of 32)")
    p.add_argument("--azimuth-bins", type=int, default=defaults.azimuth_bins, help="azimuth bins over 360 deg")
    p.add_argument(
        "--elevation-bins", type=int, default=defaults.elevation_bins, help="elevation bins over [-90, 90] deg"
    )
    p.add_argument("--theta-bins", type=int, default=defaults.theta_bins, help="in-plane rotation bins over 360 deg")
    p.add_argument("--dropout", type=float, default=defaults.dropout, help="dropout before the linear heads")
    p.add_argument("--no-pretrained", action="store_true", help="start the encoder from random weights")
    p.add_argument(
        "--encoder-lr-scale",
        type=float,
        default=None,
        help="learning-rate multiplier of the early encoder stages (default 0.1, as lite0_128)",
    )
    p.add_argument("--offset-weight", type=float, default=1.0, help="weight of the offset L1 terms")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.train_classifier", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="data cache directory with train.jsonl, val.jsonl and images")
    p.add_argument("--out", required=True, help="run directory for logs and checkpoints")
    _add_model_flags(p)
    budget = p.add_mutually_exclusive_group(required=True)
    budget.add_argument("--steps", type=int, help="optimiser steps of the run")
    budget.add_argument("--epochs", type=float, help="epochs of the run")
    budget.add_argument("--time-budget-minutes", type=float, help="wall-clock minutes of the run")
    p.add_argument("--batch-size", type=int, default=16, help="crops per optimiser step and process")
    p.add_argument("--lr", type=float, default=2.5e-4, help="learning rate (default 2.5e-4, as training.train)")
    p.add_argument(
        "--lr-drop-at",
        type=float,
        default=None,
        help="fraction of the run after which the rate is multiplied by --lr-drop-factor (default never)",
    )
    p.add_argument("--lr-drop-factor", type=float, default=0.1, help="learning-rate multiplier of --lr-drop-at")
    add_process_flags(p)
    p.add_argument("--resume", default=None, help="classifier checkpoint to continue (weights, optimiser, step)")
    p.add_argument(
        "--init-from",
        default=None,
        help="classifier checkpoint whose weights start a new run (fresh optimiser and schedule)",
    )
    add_logging_flags(p, val_every_zero="the end")
    add_recipe_flags(p)
    # The loaders and recipe checks of training.train read these; the classifier has one stage and no heatmap.
    p.set_defaults(curriculum="none", start_stage=1, sigma=None)
    return p


def model_config(args: argparse.Namespace) -> ClassifierConfig:
    return ClassifierConfig(
        input_size=args.input_size,
        azimuth_bins=args.azimuth_bins,
        elevation_bins=args.elevation_bins,
        theta_bins=args.theta_bins,
        pretrained=not args.no_pretrained,
        dropout=args.dropout,
    )


def make_budget(args: argparse.Namespace, steps_per_epoch: int) -> StageBudget:
    """The whole budget in the last stage (the curriculum's first two stages are empty)."""
    if args.time_budget_minutes is not None:
        return StageBudget(seconds=(0.0, 0.0, 60.0 * args.time_budget_minutes))
    steps = args.steps if args.steps is not None else round(args.epochs * steps_per_epoch)
    return StageBudget(steps=(0, 0, int(steps)))


def classifier_step(
    model: nn.Module,
    batch: dict[str, Any],
    optimizer: torch.optim.Optimizer,
    stage: int,
    loss_config: ClassifierLossConfig,
    precision: Precision,
    progress: Progress,
) -> dict[str, float]:
    """One optimiser step (``training.step.train_step``'s signature); the loss terms as floats, raising
    ``NonFiniteLossError`` on a non-finite one."""
    image = batch["image"]
    if precision.channels_last:
        image = image.contiguous(memory_format=torch.channels_last)
    with precision.autocast():
        outputs = model(image)
    terms = classifier_loss(outputs, batch_targets(model, batch, image.device), batch["viewpoint_valid"], loss_config)
    values = dict(zip(TERM_NAMES, torch.stack([terms[n].detach() for n in TERM_NAMES]).tolist()))
    check_finite(values, progress)
    precision.backward_and_step(terms["total"], optimizer)
    return values


def _bare(model: nn.Module) -> ViewpointClassifier:
    return model.module if hasattr(model, "module") else model


def batch_targets(model: nn.Module, batch: dict[str, Any], device: torch.device) -> dict[str, torch.Tensor]:
    """Bin / offset targets of a batch's rotations (N, 3, 3) and fold orders, as tensors on ``device``."""
    rotations = batch["rotation"].detach().cpu().numpy()
    fold = batch["fold_order"].cpu().numpy() if "fold_order" in batch else np.ones(len(rotations))
    targets = classifier_targets(rotations, fold, _bare(model).config)
    return {k: torch.from_numpy(v).to(device) for k, v in targets.items()}


def _symmetry(order: int) -> Symmetry:
    """A dataset item's ``symmetry_order`` (1 none, k discrete, 0 continuous) as a Symmetry."""
    return Symmetry.continuous() if order == 0 else Symmetry.discrete(order) if order > 1 else Symmetry()


@torch.no_grad()
def classifier_validation(
    model: nn.Module, loader, stage: int, loss_config: ClassifierLossConfig, precision: Precision
) -> dict[str, float]:
    """Validation figures: mean loss terms (``val_`` prefix), and ``rotation_metrics`` of the plain and (``sym_``)
    symmetry-aware errors of the decoded rotations against the items' rotations (crop view frames)."""
    was_training = model.training
    model.eval()
    sums, batches, plain, aware = dict.fromkeys(TERM_NAMES, 0.0), 0, [], []
    for batch in loader:
        batch = to_device(batch, precision.device)
        with precision.autocast():
            outputs = model(batch["image"])
        terms = classifier_loss(
            outputs, batch_targets(model, batch, batch["image"].device), batch["viewpoint_valid"], loss_config
        )
        for name in TERM_NAMES:
            sums[name] += float(terms[name])
        batches += 1
        valid = batch["viewpoint_valid"].cpu().numpy().astype(bool)
        rotations = decode_rotations(outputs, model.config)[valid]
        orders = batch["symmetry_order"].cpu().numpy()[valid]
        p, s = paired_errors(
            list(rotations),
            batch["rotation"].cpu().numpy()[valid].astype(np.float64),
            [_symmetry(int(k)) for k in orders],
        )
        plain += p.tolist()
        aware += s.tolist()
    model.train(was_training)
    if batches == 0:
        raise ValueError("classifier_validation: the loader yielded no batches; the validation split may be empty")
    figures = {f"val_{name}": value / batches for name, value in sums.items()}
    figures.update(rotation_metrics(np.asarray(plain, dtype=np.float64)))
    figures.update({f"sym_{k}": v for k, v in rotation_metrics(np.asarray(aware, dtype=np.float64)).items()})
    return figures


def starting_point(
    args: argparse.Namespace, model: nn.Module, optimizer, config: ClassifierConfig
) -> tuple[Progress, dict[str, Any]]:
    """``--resume``: weights, optimiser, progress, last figures; ``--init-from``: weights only; else afresh."""
    path = args.resume or args.init_from
    if not path:
        return Progress(stage=NUM_STAGES), {}
    checkpoint = load_checkpoint(path)
    if config_from_dict(checkpoint["model_config"]) != config:
        raise ValueError(
            f"{path}: its model config {checkpoint['model_config']} is not this run's "
            f"{config.to_dict()}; pass the flags it was trained with"
        )
    model.load_state_dict(checkpoint["model"])
    if not args.resume:
        return Progress(stage=NUM_STAGES), {}
    if checkpoint.get("optimizer"):
        optimizer.load_state_dict(checkpoint["optimizer"])
    return Progress.from_dict(checkpoint["progress"]), dict(checkpoint.get("metrics", {}))


def build_run(args: argparse.Namespace, ddp: Distributed, device: torch.device) -> TrainingRun:
    """Model (seeded by ``--seed``), optimiser, loaders, budget and starting point of a classifier run."""
    config = model_config(args)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True  # fixed input size, as training.train
    torch.manual_seed(args.seed)
    bare = ViewpointClassifier(config).to(device)
    if args.freeze_bn:
        freeze_bn_statistics(bare)
    if args.channels_last:
        bare = bare.to(memory_format=torch.channels_last)
    optimizer = make_optimizer(args, classifier_param_groups(bare, args.lr, args.encoder_lr_scale))
    train_loader, val_loader, sampler = build_loaders(args, config, ddp)
    progress, metrics = starting_point(args, bare, optimizer, config)
    run = TrainingRun(
        model=wrap_model(bare, ddp, device),
        optimizer=optimizer,
        train_loader=train_loader,
        val_loader=val_loader,
        sampler=sampler,
        budget=make_budget(args, len(train_loader)),
        loss_config=ClassifierLossConfig(args.offset_weight),
        precision=Precision(device, enabled=not args.no_amp, cpu_bf16=args.cpu_bf16, channels_last=args.channels_last),
        ddp=ddp,
        train_config=train_config(args, ddp),
        out=args.out if ddp.is_main else None,
        progress=progress,
        metrics=metrics,
        step_fn=classifier_step,
        validate_fn=classifier_validation,
    )
    if ddp.is_main:
        prepare_run_dir(args, run, config, TRAIN_COLUMNS, VAL_COLUMNS)
        print(f"precision: {run.precision.path}", file=sys.stderr)
    return run


def check_arguments(args: argparse.Namespace) -> None:
    """Flag combinations argparse cannot check; SystemExit naming the flags."""
    if args.batch_size < 1 or args.workers < 0 or args.log_every < 1:
        raise SystemExit("--batch-size and --log-every must be >= 1 and --workers >= 0")
    if args.curriculum != "none" or args.dense_targets == "on":
        raise SystemExit("the classifier has no StarMap channels: --curriculum stages and --dense-targets do not apply")
    if args.resume and args.init_from:
        raise SystemExit("--resume continues a run, --init-from starts a new one from its weights: pass one")
    if args.steps is not None and args.steps < 1 or args.epochs is not None and not args.epochs > 0:
        raise SystemExit("--steps must be >= 1 and --epochs > 0")
    if args.time_budget_minutes is not None and not args.time_budget_minutes > 0:
        raise SystemExit("--time-budget-minutes must be > 0")
    if args.encoder_lr_scale is not None and not args.encoder_lr_scale > 0:
        raise SystemExit(f"--encoder-lr-scale must be > 0, got {args.encoder_lr_scale}")
    check_recipe(args)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    check_arguments(args)
    args.dense_targets = False  # the classifier has no CanView or depth channels to densify
    return execute("training.train_classifier", argv, args, build_run)


if __name__ == "__main__":
    main()
