"""INT8 against FP32 accuracy (Acc@pi/6) of the shipped, trained model, where it and its data exist.

It needs ``starmap_ros/models/starmap_default.onnx``, its INT8 sibling ``starmap_default_int8.onnx`` (the
node's ``precision: int8`` file) and an evaluation cache (``--accuracy-data``: a synthetic cache with a test
split, ``python -m training.synthetic.generate``). Both models are scored by ``training.evaluate`` (the
paper's protocol through the runtime core) on the same objects; otherwise the figure is reported as pending.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from starmap_ros.ros.parameters import int8_sibling

SHIPPED = Path(__file__).resolve().parents[1] / "starmap_ros" / "models" / "starmap_default.onnx"


def _acc_pi6(model: Path, data: Path, split: str, max_objects: int, threads: int) -> float:
    from training.evaluate import main as evaluate_main

    with tempfile.TemporaryDirectory() as out:
        report = evaluate_main(
            [
                "--model",
                str(model),
                "--data",
                str(data),
                "--out",
                out,
                "--split",
                split,
                "--max-objects",
                str(max_objects),
                "--latency-runs",
                "0",
                "--threads",
                str(threads),
                "--no-progress",
            ]
        )
    return float(report["splits"][split]["rotation"]["predicted/depth"]["overall"]["acc_pi6"])


def _preset_of(model: Path) -> str:
    """The preset name whose architecture the model's training config records ("shipped" if none matches)."""
    import onnx

    from starmap_ros.runtime.model_spec import ModelSpec
    from training.presets import PRESETS

    metadata = {p.key: p.value for p in onnx.load(str(model), load_external_data=False).metadata_props}
    recorded = ModelSpec.from_metadata(metadata).config().get("model_config", {})
    return next((name for name, config in PRESETS.items() if config.to_dict() == recorded), "shipped")


def measure_accuracy(
    data: Path | None, threads: int, max_objects: int = 500, split: str = "test", model: Path = SHIPPED
) -> dict:
    """{"status": "measured", FP32 and INT8 Acc@pi/6, the drop in points} or {"status": "pending", reason}."""
    int8 = int8_sibling(model)
    if not model.is_file() or not int8.is_file():
        return {
            "status": "pending",
            "reason": f"pending trained model ({model.name} and {int8.name} in starmap_ros/models/)",
        }
    if data is None or not (Path(data) / f"{split}.jsonl").is_file():
        return {
            "status": "pending",
            "reason": f"pending evaluation data (pass --accuracy-data DIR with {split}.jsonl)",
        }
    fp32_acc = _acc_pi6(model, Path(data), split, max_objects, threads)
    int8_acc = _acc_pi6(int8, Path(data), split, max_objects, threads)
    preset = _preset_of(model)
    return {
        "status": "measured",
        "scope": f"shipped model, {split} split, first {max_objects} objects",
        "fp32_acc_pi6": fp32_acc,
        "int8_acc_pi6": int8_acc,
        "acc_pi6_drop_points": 100.0 * (fp32_acc - int8_acc),
        "by_preset": {preset: {"fp32": fp32_acc, "int8": int8_acc}},
    }
