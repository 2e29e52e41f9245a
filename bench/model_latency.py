"""Per-crop model latency: ONNX Runtime FP32 and INT8 (the node's ``StarMapSession``) against PyTorch eager on
the same weights and threads, at batch 1 and 8, measured interleaved; ``ort_fp32_spin`` is the FP32 session
with spinning threads (the node runs without: an idle node must not keep a core busy), timed right after.

Figures are milliseconds per crop (one call's time / batch). PyTorch runs the same ``StackedHourglass`` in
eval mode under ``torch.inference_mode`` with ``torch.set_num_threads(threads)``, the ONNX Runtime sessions
use ``threads`` intra-op threads (the node's session options). The parity row says how far each ONNX model's
output is from PyTorch's on the timed input (max abs difference), so a fast but wrong export shows.
"""

from __future__ import annotations

import numpy as np

from bench.models import BenchModel, random_crops
from bench.timing import measure_interleaved, ratio, scaled, summarize
from starmap_ros.runtime.session import StarMapSession

BACKENDS = ("torch_eager", "ort_fp32", "ort_int8", "ort_fp32_spin")


def _input(model: BenchModel, batch: int, seed: int) -> np.ndarray:
    return model.spec.normalize(random_crops(batch, model.input_size, seed))


def _cases(model: BenchModel, sessions: dict, x: np.ndarray) -> tuple[dict, dict]:
    """Callables per backend, and each backend's output on ``x`` (for the parity check)."""
    import torch

    tensor = torch.from_numpy(x)

    def eager():
        with torch.inference_mode():
            return model.torch_model(tensor)[-1]

    cases = {"torch_eager": eager}
    outputs = {"torch_eager": eager().numpy()}
    for name, session in sessions.items():
        cases[name] = lambda s=session: s.run(x)
        outputs[name] = session.run(x)
    return cases, outputs


def measure_model_latency(model: BenchModel, threads: int, repeats: dict[int, int], seed: int = 0) -> dict:
    """Latency of ``model`` per batch size in ``repeats`` (batch -> timed rounds).

    Returns {"preset", "gflop_per_crop", "batches": {batch: {"per_crop_ms": {backend: summary},
    "ratios": {...}, "max_abs_diff_vs_torch": {...}}}}.
    """
    import torch

    torch.set_num_threads(int(threads))
    sessions = {"ort_fp32": StarMapSession(model.fp32_path, threads=threads)}
    if model.int8_path is not None:
        sessions["ort_int8"] = StarMapSession(model.int8_path, threads=threads)
    # the node runs without spinning; the same FP32 model with spinning threads shows what that costs. It is
    # timed in its own block after the others: its threads keep spinning a while after each call and would
    # slow down whichever case ran next.
    spinning = StarMapSession(model.fp32_path, threads=threads, spinning=True)
    result = {
        "preset": model.preset,
        "gflop_per_crop": model.torch_gflop,
        "threads": int(threads),
        "batches": {},
    }
    for batch, rounds in sorted(repeats.items()):
        x = _input(model, batch, seed + batch)
        cases, outputs = _cases(model, sessions, x)
        times = measure_interleaved(cases, rounds, warmup=1)
        times.update(measure_interleaved({"ort_fp32_spin": lambda x=x: spinning.run(x)}, rounds, warmup=1))
        per_crop = {name: scaled(summarize(values), 1.0 / batch) for name, values in times.items()}
        ratios = {"ort_fp32_speedup_vs_torch": ratio(per_crop["torch_eager"], per_crop["ort_fp32"])}
        if "ort_int8" in per_crop:
            ratios["int8_speedup_vs_fp32"] = ratio(per_crop["ort_fp32"], per_crop["ort_int8"])
        ratios["spinning_speedup_vs_fp32"] = ratio(per_crop["ort_fp32"], per_crop["ort_fp32_spin"])
        diffs = {
            name: float(np.max(np.abs(out - outputs["torch_eager"])))
            for name, out in outputs.items()
            if name != "torch_eager"
        }
        result["batches"][int(batch)] = {
            "per_crop_ms": per_crop,
            "ratios": ratios,
            "max_abs_diff_vs_torch": diffs,
        }
    return result
