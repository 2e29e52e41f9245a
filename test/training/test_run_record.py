"""The chain's committed record (training.run_record): saved from run directories, read when they are gone,
by the model card and the validation curves alike."""

import json
import os
import re

import pytest

from training import val_curve
from training.model_card import _training_lines, run_chain
from training.run_record import main as record_main
from training.run_record import run_file, save_record

VAL_LOG = "step,acc_pi6,med_err_deg,elapsed_s\n100,0.25,40.0,60.0\n200,0.5,30.0,120.0\n"


def _write_run(folder, name: str, wall_s: float, init_from: str | None) -> str:
    run = folder / name
    run.mkdir(parents=True)
    train = {"preset": "tiny", "command": f"python -m training.train --out {name}", "init_from": init_from,
             "batch_size": 4, "lr": 1e-3, "optimizer": "rmsprop", "lr_drop_factor": 0.1, "lr_drop_at": 0.8,
             "no_augment": False, "curriculum": "none", "time_budget_minutes": wall_s / 60}
    (run / "config.json").write_text(json.dumps({"model": {"network": "hourglass"}, "loss": {"starmap_weight": 1},
                                                 "train": train, "steps_per_epoch": 10}))
    (run / "summary.json").write_text(json.dumps({"wall_time_s": wall_s, "progress": {"step": 20},
                                                  "metrics": {"n": 8, "acc_pi6": 0.5, "med_err_deg": 30.0}}))
    (run / "val_log.csv").write_text(VAL_LOG)
    (run / "last.pt").write_bytes(b"weights stay behind")
    return str(run)


def test_a_saved_chain_is_read_back_after_its_run_directories_are_gone(tmp_path):
    parent = _write_run(tmp_path / "runs", "a", 600.0, None)
    child = _write_run(tmp_path / "runs", "b", 300.0, os.path.join(parent, "last.pt"))
    record = str(tmp_path / "record")
    written = save_record(run_chain(child, record), record)
    assert sorted(os.path.basename(p) for p in written) == ["config.json"] * 2 + ["summary.json"] * 2 + \
        ["val_log.csv"] * 2  # no checkpoint: the record is text only
    before = _training_lines(child)
    for run in (parent, child):
        for name in os.listdir(run):
            os.remove(os.path.join(run, name))
        os.rmdir(run)
    assert run_file(child, "summary.json", record) == os.path.join(record, "b", "summary.json")
    assert run_chain(child, record) == [os.path.normpath(parent), os.path.normpath(child)]
    after = _training_lines(child, record)
    curve = val_curve.read_curve(child, val_curve.chain_offset_s(child, {parent, child}, record), record)
    def where_from(lines):  # the card names the summary.json it read: the run's, then the record's
        return [re.sub(r"`[^`]*/summary\.json`", "`summary.json`", line) for line in lines]

    assert where_from(after) == where_from(before) and after != before
    assert "Total training wall time over the 2 runs: 15.0 min." in after
    assert curve.hours == ((600 + 60) / 3600, (600 + 120) / 3600) and curve.acc_pi6 == (0.25, 0.5)


def test_a_lost_run_keeps_the_card_lines_of_its_record(tmp_path):
    record = tmp_path / "record" / "old"
    record.mkdir(parents=True)
    lines = ["- Trained 9 steps in 2.0 min wall time.", "- Final validation: Acc@pi/6 0.600."]
    (record / "config.json").write_text(json.dumps({"model": {}, "train": {"preset": "tiny", "init_from": None},
                                                    "card_lines": lines, "record_source": "from an old card"}))
    (record / "summary.json").write_text(json.dumps({"wall_time_s": 120.0}))
    child = _write_run(tmp_path / "runs", "new", 60.0, "runs/old/last.pt")
    text = _training_lines(child, str(tmp_path / "record"))
    assert text[text.index("Run 1 of 2: `runs/old`") + 2: text.index("Run 1 of 2: `runs/old`") + 4] == lines
    assert any("from an old card" in line for line in text)
    assert "Total training wall time over the 2 runs: 3.0 min." in text


def test_oversized_files_are_refused(tmp_path, monkeypatch):
    run = _write_run(tmp_path / "runs", "big", 60.0, None)
    monkeypatch.setattr("training.run_record.MAX_FILE_BYTES", 10)
    with pytest.raises(SystemExit, match="not a run's log"):
        record_main(["--chain", run, "--record-dir", str(tmp_path / "record")])


def test_the_committed_record_holds_the_shipped_models_chain():
    """The shipped model's run and every run it descends from have a record in the repo, so the card can be
    written on a machine that trained none of them."""
    from starmap_ros.runtime.model_spec import ModelSpec
    from training.export import read_metadata

    spec = ModelSpec.from_metadata(read_metadata("starmap_ros/models/starmap_default.onnx"))
    shipped = os.path.normpath(spec.config()["train_config"]["out"])
    chain = run_chain(shipped)
    assert chain[0] == "runs/lite0_c1" and chain[-1] == shipped and len(chain) >= 5
    for run in chain:
        with open(run_file(run, "summary.json")) as f:
            assert json.load(f)["wall_time_s"] > 0
        with open(run_file(run, "val_log.csv")) as f:
            assert len(f.readlines()) > 2
