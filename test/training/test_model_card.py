"""The model card's data, network, aim and section lines (training.model_card) on hand-written inputs."""

import pytest

from training import model_card


def test_real_meshes_are_listed_per_source_with_their_licence():
    manifest = {"config": {"real_models": "abc123"},
                "real_models": {"train": ["torcs/a", "torcs/b", "morse/c"], "val": ["torcs/a", "morse/c"]}}
    (line,) = model_card._real_mesh_lines(manifest)
    assert "3 real registry meshes" in line and "`morse` 1 (morse-simulator-data, BSD-3-clause)" in line
    assert "`torcs` 2 (torcs-data, GPL-2+" in line and "abc123" in line
    assert "no third-party mesh" in model_card._real_mesh_lines({"config": {}})[0]


def test_network_and_recipe_words_follow_the_config():
    assert "EfficientNet-Lite0" in model_card.network_line({"model": {"network": "lite0"}})
    assert "stacked Hourglass" in model_card.network_line({"model": {"num_stacks": 2}})
    adamw = {"optimizer": "adamw", "lr": 1e-3, "weight_decay": 0.01, "warmup_steps": 300, "schedule": "cosine",
             "min_lr_factor": 0.01}
    assert model_card._optimiser_words(adamw) == ("AdamW lr 0.001 (weight decay 0.01), 300 warm-up steps, cosine "
                                                  "decay to 0.01 x lr over the budget")
    rms = {"lr": 2.5e-4, "lr_drop_factor": 0.1, "lr_drop_at": 0.8}
    assert model_card._optimiser_words(rms) == "RMSprop lr 0.00025, lr x0.1 after 0.8 of the last stage"
    assert model_card._target_words({"fold_symmetry": True, "channels_last": True}) == \
        "; symmetry folded, channels_last"


def test_aim_is_judged_on_the_symmetry_aware_error_with_the_plain_beside_it():
    def entry(acc, med):
        return {"predicted/depth": {"overall": {"acc_pi6": acc, "med_err_deg": med}}}

    report = {"splits": {"test": {"rotation": entry(0.80, 12.0), "rotation_sym": entry(0.86, 9.0)}}}
    (line,) = model_card._aim_lines(report)
    assert "Acc@pi/6 0.860, MedErr 9.0 deg (plain, the paper's protocol: 0.800, 12.0 deg): **met**" in line


def test_a_section_file_becomes_a_level_two_heading(tmp_path):
    path = tmp_path / "table.md"
    path.write_text("# Accuracy and latency\n\nsome text\n## Sub\n")
    text = model_card._section_text(str(path))
    assert text.splitlines()[0] == "## Accuracy and latency" and "### Sub" in text and f"(`{path}`)" in text
    with pytest.raises(SystemExit, match="does not exist"):
        model_card._section_text(str(tmp_path / "missing.md"))


def test_a_run_without_curriculum_is_described_as_such():
    base = {"curriculum": "none", "time_budget_minutes": 100.0, "stage_fractions": [0.2, 0.2, 0.6]}
    tuned = model_card._curriculum_line({**base, "init_from": "runs/a/last.pt"})
    assert "weights of `runs/a/last.pt`" in tuned and "every head trained from step 0; a 100.0 min" in tuned
    assert "stage" not in tuned  # no stage shares or start stage for a run without stages
    assert model_card._curriculum_line(base).startswith("- No curriculum: every head")
    staged = model_card._curriculum_line({**base, "curriculum": "stages", "init_from": "r/last.pt", "start_stage": 3})
    assert "starting in stage 3; stage shares [0.2, 0.2, 0.6]" in staged


def _manifest(train: int) -> dict:
    return {"config": {"train": train, "val": 2, "test": 3, "novel": 1, "size": 64, "seed": 7, "image_format": "png",
                       "seen_categories": ["car"], "novel_categories": ["boat"]},
            "splits": {"train": {"samples": train}, "val": {"samples": 2}, "test": {"samples": 3},
                       "novel": {"samples": 1}}}


def test_the_data_section_comes_from_the_runs_record_not_an_evaluation_only_folder(tmp_path):
    import json

    data, run = tmp_path / "data", tmp_path / "run"
    data.mkdir()
    run.mkdir()
    (data / "manifest.json").write_text(json.dumps(_manifest(0)))  # regenerated for evaluation only
    with pytest.raises(SystemExit, match="--plan-only"):
        model_card._data_lines(str(run), str(data))
    (run / "data_manifest.json").write_text(json.dumps(_manifest(40)))
    lines = model_card._data_lines(str(run), str(data))
    assert "--train 40 --val 2" in lines[0] and "train 40, val 2, test 3, novel 1" in lines[1]
    (run / "data_manifest.json").unlink()
    (data / "manifest.json").write_text(json.dumps(_manifest(12)))  # the training data itself is here
    assert "--train 12 " in model_card._data_lines(str(run), str(data))[0]


def test_the_data_section_names_the_extra_categories_a_run_trained_on(tmp_path):
    import json

    run = tmp_path / "run"
    run.mkdir()
    (run / "data_manifest.json").write_text(json.dumps(_manifest(40)))
    lines = model_card._data_lines(str(run), str(tmp_path))
    assert "--extra-categories" not in lines[0] and "Extra categories" not in lines[1]
    manifest = _manifest(40)
    manifest["config"]["extra_categories"] = ["motorbike", "train"]
    (run / "data_manifest.json").write_text(json.dumps(manifest))
    lines = model_card._data_lines(str(run), str(tmp_path))
    assert lines[0].endswith("--extra-categories motorbike,train` (png images).")
    assert "Extra categories (train and val splits only" in lines[1] and "motorbike, train." in lines[1]


def test_training_only_data_names_where_the_held_out_objects_are(tmp_path):
    import json

    run = tmp_path / "run"
    run.mkdir()
    manifest = _manifest(40)
    manifest["splits"]["test"] = {"samples": 0}
    manifest["splits"]["novel"] = {"samples": 0}
    (run / "data_manifest.json").write_text(json.dumps(manifest))
    lines = model_card._data_lines(str(run), "data/train_only", "data/eval")
    assert "train 40, val 2." in lines[1] and "test 0" not in lines[1]
    assert lines[1].endswith("It has no test or novel split: the tables' test and novel objects are those of "
                             "`data/eval`.")
    (run / "data_manifest.json").write_text(json.dumps(_manifest(40)))
    assert "It has no" not in model_card._data_lines(str(run), "data/train_only", "data/eval")[1]
