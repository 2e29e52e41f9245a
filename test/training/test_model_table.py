"""The accuracy/latency table (training.model_table) and the validation curves (training.val_curve) on tiny
ONNX models and hand-written report and log files."""

import csv
import json

import pytest

from test.runtime.tiny_model import build_tiny_model
from training import model_table, val_curve


def write_report(folder, splits: dict[str, tuple[float, float]], key: str = model_table.KEY) -> str:
    """report.json with split -> (plain, symmetry-aware) overall Acc@pi/6 under ``key`` (the depth solver's)."""
    folder.mkdir(parents=True, exist_ok=True)
    body = {s: {"n": 10, "rotation": {key: {"overall": {"acc_pi6": p, "acc_pi18": p / 2,
                                                        "med_err_deg": 40 - 10 * p}}},
                "rotation_sym": {key: {"overall": {"acc_pi6": q, "acc_pi18": q / 2,
                                                   "med_err_deg": 40 - 10 * q}}}}
            for s, (p, q) in splits.items()}
    (folder / "report.json").write_text(json.dumps({"splits": body}))
    return str(folder)


def test_table_measures_every_model_and_chooses_the_best_affordable(tmp_path, capsys):
    small = build_tiny_model(tmp_path / "small.onnx", input_size=32, output_size=8)
    large = build_tiny_model(tmp_path / "large.onnx", input_size=128, output_size=32)
    ref = write_report(tmp_path / "ref", {"test": (0.4, 0.5), "novel": (0.2, 0.25)})
    better = write_report(tmp_path / "better", {"test": (0.6, 0.7)})
    realmesh = write_report(tmp_path / "better_real", {"realmesh": (0.3, 0.35)})
    args = ["--out", str(tmp_path / "out"), "--runs", "5", "--threads", "1", "--reference", "ref",
            "--model", f"ref={small}:{ref}", "--model", f"better={large}:{better},{realmesh}"]
    assert model_table.main(args + ["--max-cost", "1000"]) == 0
    result = json.loads((tmp_path / "out" / "model_table.json").read_text())
    rows = {r["name"]: r for r in result["rows"]}
    assert result["chosen"] == "better" and rows["ref"]["cost"] == 1.0 and rows["better"]["ms_per_crop"] > 0
    assert rows["better"]["splits"]["realmesh"]["sym_acc_pi6"] == 0.35  # merged from the second folder
    assert "0.700 (0.600)" in (tmp_path / "out" / "model_table.md").read_text()
    # a budget below the larger model's cost keeps the reference
    assert model_table.choose(result["rows"], "ref", rows["better"]["cost"] * 0.99) == "ref"
    assert model_table.main(args[:-4] + ["--model", f"x={small}"]) == 2
    assert "expected NAME=MODEL.onnx" in capsys.readouterr().err


def test_a_baseline_row_has_accuracy_but_no_latency_and_is_never_chosen(tmp_path, capsys):
    small = build_tiny_model(tmp_path / "small.onnx", input_size=32, output_size=8)
    ref = write_report(tmp_path / "ref", {"test": (0.4, 0.5)})
    classifier = write_report(tmp_path / "cls", {"test": (0.8, 0.9), "novel": (0.1, 0.2)}, key="predicted/classifier")
    args = ["--out", str(tmp_path / "out"), "--runs", "3", "--threads", "1", "--reference", "ref",
            "--model", f"ref={small}:{ref}", "--baseline", f"classifier={classifier}"]
    assert model_table.main(args) == 0
    result = json.loads((tmp_path / "out" / "model_table.json").read_text())
    rows = {r["name"]: r for r in result["rows"]}
    assert result["chosen"] == "ref" and rows["classifier"]["ms_per_crop"] is None
    assert rows["classifier"]["splits"]["test"]["sym_acc_pi6"] == 0.9  # read under its own key
    assert "classifier (baseline, not for the node) | - | - | 0.900 (0.800)" in capsys.readouterr().out
    assert model_table.main(args[:-2] + ["--baseline", "classifier"]) == 2
    assert "expected NAME=REPORT_DIR" in capsys.readouterr().err


def test_missing_report_names_the_command(tmp_path):
    with pytest.raises(SystemExit, match="training.evaluate"):
        model_table.merged_splits((str(tmp_path / "nowhere"),))


def write_run(folder, rows: list[tuple[float, float]], wall_s: float, init_from: str | None = None) -> str:
    folder.mkdir(parents=True)
    with open(folder / "val_log.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["step", "acc_pi6", "med_err_deg", "elapsed_s"])
        writer.writerows([i, acc, 90 - 60 * acc, t] for i, (t, acc) in enumerate(rows))
    (folder / "config.json").write_text(json.dumps({"train": {"init_from": init_from}}))
    (folder / "summary.json").write_text(json.dumps({"wall_time_s": wall_s}))
    return str(folder)


def test_a_chain_reads_as_one_curve(tmp_path):
    first = write_run(tmp_path / "first", [(360.0, 0.1), (3600.0, 0.3)], wall_s=3600.0)
    second = write_run(tmp_path / "second", [(1800.0, 0.5)], 1800.0, init_from=f"{first}/last.pt")
    out = tmp_path / "plots" / "curves.png"
    val_curve.main(["--run", first, "--run", second, "--out", str(out)])
    assert out.stat().st_size > 1000
    points = list(csv.DictReader(open(out.with_suffix(".csv"))))
    assert [(p["run"], float(p["hours"])) for p in points] == [("first", 0.1), ("first", 1.0), ("second", 1.5)]
    alone = val_curve.read_curve(second, val_curve.chain_offset_s(second, {second}))
    assert alone.hours == (0.5,)  # its parent not listed: no offset
    by_chain = tmp_path / "plots" / "chain.png"
    val_curve.main(["--chain", second, "--out", str(by_chain)])  # the ancestors found from --init-from
    assert by_chain.with_suffix(".csv").read_text() == out.with_suffix(".csv").read_text()


def better_row_table(tmp_path, runs: int, reference: str, better: list[str]) -> tuple[dict, dict]:
    """model_table over the reference row ``NAME=MODEL`` (test 0.5 symmetry-aware) and one more row given as
    [option, NAME=MODEL] with a better report (0.7); (the JSON result, rows by name)."""
    plain = write_report(tmp_path / "plain", {"test": (0.4, 0.5)})
    higher = write_report(tmp_path / "better", {"test": (0.6, 0.7)})
    args = ["--out", str(tmp_path / "out"), "--runs", str(runs), "--threads", "1",
            "--reference", reference.partition("=")[0], "--model", f"{reference}:{plain}", better[0],
            f"{better[1]}:{higher}"]
    assert model_table.main(args) == 0
    result = json.loads((tmp_path / "out" / "model_table.json").read_text())
    return result, {r["name"]: r for r in result["rows"]}


def test_a_flip_test_row_is_timed_flip_tested_and_never_chosen(tmp_path):
    model = build_tiny_model(tmp_path / "m.onnx", input_size=128, output_size=32)
    result, rows = better_row_table(tmp_path, 21, f"m={model}", ["--flip-model", f"m_flip={model}"])
    assert result["chosen"] == "m" and rows["m_flip"]["flip"] and not rows["m"]["flip"]
    assert rows["m_flip"]["cost"] > 1.2  # two model calls per crop (interleaved medians of the same model)
    assert "m_flip (node flip_test: true)" in (tmp_path / "out" / "model_table.md").read_text()


def test_a_quantized_row_is_timed_and_shown_but_never_chosen(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    model = build_tiny_model(tmp_path / "m.onnx", input_size=32, output_size=8)
    graph = onnx.load(model)
    # a QuantizeLinear / DequantizeLinear pair on the input, as a QDQ model has: still the same contract
    first = graph.graph.node[0]
    source = first.input[0]
    graph.graph.initializer.extend([helper.make_tensor("q_scale", TensorProto.FLOAT, [], [0.05]),
                                    helper.make_tensor("q_zero", TensorProto.INT8, [], [0])])
    quantize = helper.make_node("QuantizeLinear", [source, "q_scale", "q_zero"], ["q_int8"])
    dequantize = helper.make_node("DequantizeLinear", ["q_int8", "q_scale", "q_zero"], ["q_float"])
    for node in graph.graph.node:
        node.input[:] = ["q_float" if name == source else name for name in node.input]
    graph.graph.node.insert(0, dequantize)
    graph.graph.node.insert(0, quantize)
    int8 = str(tmp_path / "m_int8.onnx")
    onnx.save(graph, int8)
    assert model_table.is_quantized(int8) and not model_table.is_quantized(model)
    result, rows = better_row_table(tmp_path, 5, f"m={model}", ["--model", f"m_int8={int8}"])
    assert result["chosen"] == "m" and rows["m_int8"]["int8"] and rows["m_int8"]["ms_per_crop"] > 0
    assert "m_int8 (INT8 sibling, not chosen)" in (tmp_path / "out" / "model_table.md").read_text()


def test_a_tie_on_the_test_split_goes_to_the_better_mean_over_the_held_out_splits():
    def row(name, **accs):
        return {"name": name, "ms_per_crop": 1.0, "splits": {s: {"sym_acc_pi6": a} for s, a in accs.items()}}

    rows = [row("ref", test=0.5), row("old", test=0.794, realmesh=0.608, novel=0.289),
            row("new", test=0.794, realmesh=0.659, novel=0.315)]
    assert model_table.choose(rows, "ref", 4.0) == "new"
    assert model_table.choose(rows[:2] + [row("new", test=0.793, realmesh=0.9, novel=0.9)], "ref", 4.0) == "old"
