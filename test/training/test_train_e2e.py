"""End to end on a tiny fake cache: the loss falls, a few steps per stage, checkpoints, resume, export, evaluate.

``make_fake_cache`` writes what the synthetic generator writes (``<split>.jsonl`` SampleRecords, images,
``templates.json``): coloured dots at the projected corners of a box, simple enough for the real
``StarMapDataset`` to read and a tiny model to start learning in a few steps. The other training tests reuse it.
"""

import csv
import json
import os

import cv2
import numpy as np
import pytest
import torch

from starmap_ros.runtime.model_spec import ModelSpec
from training.checkpoint import load_checkpoint, model_from_checkpoint
from training.dataset import StarMapDataset
from training.evaluate import main as evaluate_main
from training.export import main as export_main
from training.export import read_metadata, spec_for_checkpoint, templates_for
from training.losses import LossConfig
from training.model import build_model
from training.model_card import _training_lines, run_chain
from training.presets import get_preset
from training.records import SampleRecord, Viewpoint, read_records, write_records
from training.step import NonFiniteLossError, Precision, Progress, train_step
from training.targets import TargetConfig
from training.train import main as train_main
from training.train import target_sigma

CORNERS = np.array([[x, y, z] for x in (-0.4, 0.4) for y in (-0.3, 0.3) for z in (-0.25, 0.25)])
NAMES = tuple(f"corner_{i}" for i in range(len(CORNERS)))
COLOURS = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (255, 0, 255), (0, 255, 255),
           (255, 128, 0), (128, 0, 255)]


def _record(split: str, index: int, rng: np.random.Generator, size: int, root: str, category: str) -> SampleRecord:
    viewpoint = Viewpoint(float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(-0.2, 0.6)),
                          float(rng.uniform(-0.2, 0.2)), distance=5.0, focal=float(size))
    view = CORNERS @ viewpoint.rotation().T  # view frame: x right, y up, z toward the camera
    scale = 0.45 * size
    centre = np.array([size / 2.0, size / 2.0])
    xy = centre + scale * np.stack([view[:, 0], -view[:, 1]], axis=1)
    image = np.full((size, size, 3), 90, np.uint8)
    for k in np.argsort(view[:, 2]):  # far to near, so near dots cover far ones
        cv2.circle(image, (int(round(xy[k, 0])), int(round(xy[k, 1]))), max(2, size // 24), COLOURS[k], -1)
    path = f"images/{split}_{index:04d}.png"
    cv2.imwrite(os.path.join(root, path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    box = (float(xy[:, 0].min() - 3), float(xy[:, 1].min() - 3), float(xy[:, 0].max() + 3), float(xy[:, 1].max() + 3))
    return SampleRecord(
        image_path=path, image_size=(size, size), category=category, instance=f"{category}_0", box=box,
        viewpoint=viewpoint, intrinsics=((size, 0.0, size / 2), (0.0, size, size / 2), (0.0, 0.0, 1.0)),
        keypoint_names=NAMES, keypoints_2d=tuple(map(tuple, xy.tolist())), visible=(True,) * len(NAMES),
        keypoints_3d=tuple(map(tuple, CORNERS.tolist())), keypoint_depth_px=tuple((scale * view[:, 2]).tolist()),
        split=split)


def make_fake_cache(root: str, counts: dict[str, int], size: int = 96, seed: int = 0) -> str:
    """Write ``counts`` (split -> number of records) into ``root``; the novel split uses another category."""
    os.makedirs(os.path.join(root, "images"), exist_ok=True)
    rng = np.random.default_rng(seed)
    for split, n in counts.items():
        category = "crate" if split == "novel" else "box"
        write_records(os.path.join(root, f"{split}.jsonl"), [_record(split, i, rng, size, root, category)
                                                            for i in range(n)])
    templates = {"categories": {c: {"names": list(NAMES), "points": CORNERS.tolist()} for c in ("box", "crate")}}
    with open(os.path.join(root, "templates.json"), "w", encoding="utf-8") as f:
        json.dump(templates, f)
    return root


def _train_args(cache: str, out: str, steps: str = "3,3,6", *extra: str) -> list[str]:
    return ["--data", cache, "--out", out, "--preset", "tiny", "--stage-steps", steps, "--batch-size", "4",
            "--workers", "0", "--val-every", "6", "--val-samples", "8", "--log-every", "2", "--no-progress",
            *extra]


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> str:
    root = str(tmp_path_factory.mktemp("cache"))
    return make_fake_cache(root, {"train": 24, "val": 8, "test": 8, "novel": 4})


def test_train_export_evaluate(cache, tmp_path):
    run = str(tmp_path / "run")
    manifest = {"config": {"train": 24, "seed": 5}, "splits": {"train": {"samples": 24}}}
    with open(os.path.join(cache, "manifest.json"), "w") as f:
        json.dump(manifest, f)
    summary = train_main(_train_args(cache, run))
    with open(os.path.join(run, "data_manifest.json")) as f:
        assert json.load(f) == manifest  # the card describes the data from the run's copy
    assert summary["progress"]["step"] == 12 and summary["progress"]["stage"] == 3
    for name in ("config.json", "train_log.csv", "val_log.csv", "last.pt", "stage1.pt", "stage2.pt", "stage3.pt",
                 "summary.json"):
        assert os.path.isfile(os.path.join(run, name)), name
    with open(os.path.join(run, "train_log.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [2, 4, 6, 8, 10, 12]
    assert [int(r["stage"]) for r in rows] == [1, 2, 2, 3, 3, 3]
    assert all(float(r["total"]) > 0 and np.isfinite(float(r["total"])) for r in rows)
    # Stage 1's total is the starmap term alone; stage 3 adds canview and depth.
    assert float(rows[0]["total"]) == pytest.approx(float(rows[0]["starmap"]), rel=1e-4)
    last = rows[-1]
    assert float(last["total"]) == pytest.approx(sum(float(last[k]) for k in ("starmap", "canview", "depth")),
                                                 rel=1e-3)

    model_path = str(tmp_path / "model.onnx")
    export_main(["--checkpoint", os.path.join(run, "last.pt"), "--out", model_path])
    checkpoint = load_checkpoint(os.path.join(run, "last.pt"))
    exported = ModelSpec.from_metadata(read_metadata(model_path))
    assert exported == spec_for_checkpoint(checkpoint, templates_for(checkpoint, None))  # one spec builder
    assert exported.config()["model_config"] == get_preset("tiny").to_dict()
    report_dir = str(tmp_path / "report")
    report = evaluate_main(["--model", model_path, "--data", cache, "--out", report_dir, "--no-progress",
                            "--latency-runs", "3", "--flip-test"])
    for name in ("report.md", "report.json", "objects.jsonl", "rotation_test.png", "rotation_novel.png"):
        assert os.path.getsize(os.path.join(report_dir, name)) > 0, name
    test = report["splits"]["test"]
    assert test["n"] == 8 and report["splits"]["novel"]["categories"] == ["crate"]
    overall = test["rotation"]["predicted/depth"]["overall"]
    assert 0.0 <= overall["acc_pi6"] <= 1.0 and 0.0 <= overall["med_err_deg"] <= 180.0
    assert 0.0 <= test["pck"]["oracle"]["mean"] <= 1.0
    assert test["channels"]["canview_z"]["n"] > 0 and test["channels"]["depth"]["rmse"] >= 0.0
    # All channels from ground truth: the conventions of targets, decode and solver agree (grid 16 here).
    assert test["rotation"]["gt_all/depth"]["overall"]["med_err_deg"] < 8.0
    with open(os.path.join(report_dir, "report.md")) as f:
        text = f.read()
    assert "Table 1" in text and "Table 2" in text and "Table 4" in text and "novel categories" in text
    assert "Regressed channels at the ground-truth keypoints" in text


def test_loss_goes_down_on_a_fixed_tiny_set(tmp_path):
    """60 stage-1 steps (seed 0, no augmentation) on 16 crops: the starmap loss falls well below both its
    start and the loss of predicting no peaks at all, i.e. the network learns where the keypoints are."""
    cache = make_fake_cache(str(tmp_path / "cache"), {"train": 16, "val": 4})
    run = str(tmp_path / "run")
    train_main(["--data", cache, "--out", run, "--preset", "tiny", "--stage-steps", "60,0,0", "--batch-size", "4",
                "--workers", "0", "--threads", "1", "--seed", "0", "--no-augment", "--lr", "1e-3",
                "--val-every", "0", "--val-samples", "4", "--log-every", "1", "--no-progress"])
    with open(os.path.join(run, "train_log.csv")) as f:
        totals = np.array([float(r["total"]) for r in csv.DictReader(f)])
    assert len(totals) == 60
    first, last = totals[:10].mean(), totals[-10:].mean()
    assert last < 0.35 * first, (first, last)
    # The all-zero output's loss: the mean squared target heatmap (the tiny preset has one stack).
    config = get_preset("tiny")
    dataset = StarMapDataset(read_records(os.path.join(cache, "train.jsonl")), cache,
                             TargetConfig(config.input_size, config.output_size, sigma=target_sigma(None, 16)))
    no_peaks = np.mean([np.mean(dataset[i]["target"][0].numpy() ** 2) for i in range(len(dataset))])
    assert last < 0.5 * no_peaks, (last, no_peaks)


def test_checkpoint_round_trip_and_resume(cache, tmp_path):
    run = str(tmp_path / "run")
    train_main(_train_args(cache, run, "2,2,2"))
    checkpoint = torch.load(os.path.join(run, "stage2.pt"), weights_only=True)
    assert checkpoint["progress"]["step"] == 4 and checkpoint["progress"]["stage"] == 2
    assert checkpoint["model_config"] == get_preset("tiny").to_dict()
    assert checkpoint["train_config"]["data"] == cache
    model = model_from_checkpoint(load_checkpoint(os.path.join(run, "stage2.pt")))
    for key, value in model.state_dict().items():
        assert torch.equal(value, checkpoint["model"][key])
    summary = train_main(_train_args(cache, run, "2,2,5", "--resume", os.path.join(run, "stage2.pt")))
    assert summary["progress"]["step"] == 9 and summary["progress"]["stage_step"] == 5
    with open(os.path.join(run, "train_log.csv")) as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps == [2, 4, 6, 8]  # rows after the resumed step were rewritten, not duplicated
    with pytest.raises(ValueError, match="preset"):
        train_main(["--data", cache, "--out", run, "--preset", "cpu_small", "--stage-steps", "1,1,1",
                    "--workers", "0", "--batch-size", "4", "--resume", os.path.join(run, "last.pt")])


def test_init_from_fine_tunes_in_the_last_stage(cache, tmp_path):
    parent = str(tmp_path / "parent")
    train_main(_train_args(cache, parent, "2,2,2"))
    parent_weights = load_checkpoint(os.path.join(parent, "last.pt"))["model"]
    child = str(tmp_path / "child")
    summary = train_main(_train_args(cache, child, "0,0,4", "--init-from", os.path.join(parent, "last.pt"),
                                     "--start-stage", "3", "--val-every", "0"))
    # A new run: its own step count, straight into stage 3, channels 1-4 kept (not zeroed), weights moved on.
    assert summary["progress"]["step"] == 4 and summary["progress"]["stage"] == 3
    with open(os.path.join(child, "train_log.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["stage"]) for r in rows] == [3, 3]
    assert not os.path.exists(os.path.join(child, "stage2.pt"))
    child_weights = load_checkpoint(os.path.join(child, "last.pt"))["model"]
    head = next(k for k in parent_weights if k.startswith("heads.") and k.endswith("weight"))
    assert torch.count_nonzero(child_weights[head][1:]) > 0
    assert any(not torch.equal(parent_weights[k], child_weights[k]) for k in parent_weights)
    # The model card adds up the chain: both runs, parent first, and their total wall time.
    assert run_chain(child) == [os.path.normpath(parent), os.path.normpath(child)]
    text = "\n".join(_training_lines(child))
    assert "Run 1 of 2" in text and "Run 2 of 2" in text and "Fine-tuning: weights of" in text
    assert "Total training wall time over the 2 runs" in text
    with pytest.raises(SystemExit):
        train_main(_train_args(cache, child, "0,0,1", "--start-stage", "3"))
    with pytest.raises(SystemExit):
        train_main(_train_args(cache, child, "0,0,1", "--init-from", os.path.join(parent, "last.pt"),
                               "--resume", os.path.join(parent, "last.pt")))


def test_time_budget_runs_all_stages(cache, tmp_path):
    summary = train_main(["--data", cache, "--out", str(tmp_path), "--preset", "tiny", "--time-budget-minutes",
                          "0.01", "--stage-fractions", "1,1,2", "--batch-size", "4", "--workers", "0",
                          "--val-every", "0", "--val-samples", "4", "--no-progress"])
    assert summary["progress"]["stage"] == 3 and summary["progress"]["step"] >= 3
    assert summary["wall_time_s"] < 30


def test_non_finite_loss_stops_with_step_and_term():
    model = build_model(get_preset("tiny"))
    optimizer = torch.optim.RMSprop(model.parameters(), lr=2.5e-4)
    g = 16
    batch = {"image": torch.full((2, 3, 64, 64), float("nan")), "target": torch.zeros(2, 5, g, g),
             "mask": torch.ones(2, 5, g, g)}
    progress = Progress(step=41, stage=2)
    with pytest.raises(NonFiniteLossError, match=r"step 41 \(stage 2\).*starmap=nan"):
        train_step(model, batch, optimizer, 2, LossConfig(), Precision(torch.device("cpu")), progress)


def test_bad_arguments_are_clear(cache, tmp_path):
    with pytest.raises(SystemExit):
        train_main(["--data", cache, "--out", str(tmp_path), "--stage-steps", "1,2"])
    with pytest.raises(ValueError, match="no train.jsonl"):
        train_main(["--data", str(tmp_path), "--out", str(tmp_path), "--stage-steps", "1,1,1", "--workers", "0"])
    with pytest.raises(ValueError, match="does not exist"):
        load_checkpoint(str(tmp_path / "missing.pt"))
