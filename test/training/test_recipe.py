"""Recipe levers of training.train (issue 13): the learning-rate schedule, --curriculum none, AdamW, and one
short run through every new flag together on a tiny generated dense cache."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from training import train
from training.recipe import lr_factor, resolve_dense_targets
from training.synthetic.generate import GenerateConfig, generate_dataset


def test_lr_factor_warmup_and_cosine():
    assert lr_factor("step", 0, 0, 0.5) == 1.0
    assert lr_factor("step", 4, 0, 0.0) == pytest.approx(0.25) and lr_factor("step", 4, 3, 0.0) == 1.0
    assert lr_factor("cosine", 0, 10, 0.0) == pytest.approx(1.0)
    assert lr_factor("cosine", 0, 10, 0.5) == pytest.approx(0.01 + 0.99 * 0.5)
    assert lr_factor("cosine", 0, 10, 1.0, min_factor=0.1) == pytest.approx(0.1)
    values = [lr_factor("cosine", 2, s, s / 10) for s in range(11)]
    assert values[0] < values[1] and all(a >= b for a, b in zip(values[1:], values[2:]))  # up, then down


def test_curriculum_none_puts_the_budget_in_stage_three():
    args = train.build_parser().parse_args(["--data", "d", "--out", "o", "--stage-steps", "2,3,5",
                                            "--curriculum", "none"])
    assert train.make_budget(args, 10).steps == (0, 0, 10)
    args = train.build_parser().parse_args(["--data", "d", "--out", "o", "--time-budget-minutes", "2",
                                            "--curriculum", "none"])
    assert train.make_budget(args, 10).seconds == pytest.approx((0.0, 0.0, 120.0))
    default = train.build_parser().parse_args(["--data", "d", "--out", "o", "--stage-steps", "2,3,5"])
    assert train.make_budget(default, 10).steps == (2, 3, 5) and default.optimizer == "rmsprop"


@pytest.fixture(scope="module")
def dense_cache(tmp_path_factory):
    out = tmp_path_factory.mktemp("recipe_cache")
    generate_dataset(out, GenerateConfig(train=8, val=4, test=0, novel=0, size=64, dense=True, template_instances=1),
                     workers=0, progress=False)
    return out


def test_every_lever_together_runs_and_is_recorded(dense_cache, tmp_path):
    out = tmp_path / "run"
    summary = train.main(["--data", str(dense_cache), "--out", str(out), "--preset", "tiny", "--stage-steps",
                          "0,0,3", "--batch-size", "4", "--workers", "0", "--no-progress", "--val-every", "0",
                          "--val-samples", "4", "--curriculum", "none", "--optimizer", "adamw",
                          "--warmup-steps", "2", "--schedule", "cosine", "--channels-last", "--cpu-bf16", "auto",
                          "--fold-symmetry", "--dense-targets", "--image-cache", "memmap", "--canview-weight", "3"])
    assert summary["progress"]["step"] == 3 and summary["progress"]["stage"] == 3
    assert np.isfinite(summary["metrics"]["val_total"]) and "sym_acc_pi6" in summary["metrics"]
    config = json.loads((out / "config.json").read_text())
    assert config["precision"].startswith("cpu ") and config["loss"]["canview_weight"] == 3.0
    assert config["train"]["dense_targets"] is True
    assert (dense_cache / "memmap" / "train.u8").exists()
    checkpoint = torch.load(out / "last.pt", weights_only=False)
    assert checkpoint["optimizer"]["param_groups"][0]["weight_decay"] == 0.01  # AdamW's


def test_dense_targets_default_to_on_only_where_every_record_has_its_depth_image(dense_cache):
    records = train.load_split(str(dense_cache), "train")
    assert resolve_dense_targets("auto", records, "d") is True and resolve_dense_targets("on", records, "d")
    assert resolve_dense_targets("off", records, "d") is False
    bare = [dataclasses.replace(r, extra={k: v for k, v in r.extra.items() if k != "depth_image"})
            for r in records[:2]] + records[2:]
    assert resolve_dense_targets("auto", bare, "d") is False  # an older cache trains as before
    with pytest.raises(SystemExit, match="2 of 8 train records in d have no depth image.*--dense"):
        resolve_dense_targets("on", bare, "d")
    base = ["--data", "d", "--out", "o", "--stage-steps", "1,1,1"]
    assert train.build_parser().parse_args(base).dense_targets == "auto"
    assert train.build_parser().parse_args([*base, "--dense-targets"]).dense_targets == "on"


def _first_train_batch_and_val_subset(cache, extra):
    args = train.build_parser().parse_args(["--data", str(cache), "--out", "o", "--preset", "tiny", "--stage-steps",
                                            "0,0,1", "--batch-size", "4", "--workers", "0", "--val-samples", "3",
                                            *extra])
    train_loader, val_loader, _ = train.build_loaders(args, train.get_preset("tiny"), train.Distributed())
    return next(iter(train_loader))["image"], list(val_loader.dataset.indices)


def test_augment_seed_varies_the_training_views_but_not_the_validation_subset(dense_cache):
    images, val = _first_train_batch_and_val_subset(dense_cache, [])
    again, val_again = _first_train_batch_and_val_subset(dense_cache, ["--augment-seed", "0"])
    other, val_other = _first_train_batch_and_val_subset(dense_cache, ["--augment-seed", "7"])
    assert torch.equal(images, again) and val == val_again  # the default is --seed
    assert not torch.equal(images, other)  # a new link of a chain sees fresh augmented views
    assert val_other == val  # while its validation curve stays on the same crops
