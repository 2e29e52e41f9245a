"""The models the suite times: a preset's Hourglass with seeded random weights, its FP32 ONNX export and its
static INT8 (QDQ) quantisation, built with the training side's ``training.export`` and ``training.quantize``.

Random weights are enough for speed (the cost of a convolution does not depend on its weights), but their
starmaps are not: hundreds of flat local maxima at arbitrary levels (all negative for the paper preset). The
last head's starmap filter is therefore rescaled (``calibrate_starmap_head``) so that on image-like crops the
highest peak of a crop sits near 1 and its 12th highest near 0.3, as with a trained model: peak thresholds
in the node's range then give trained-like keypoint counts (the decode, solve and id costs scale with them).
The ONNX files carry a ``ModelSpec`` with one category template (``BENCH_CATEGORY``, 10 keypoints) so that the
pipeline assigns keypoint ids exactly as it does for a trained model.
"""

from __future__ import annotations

import logging
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from onnxruntime.quantization import CalibrationDataReader

from starmap_ros.runtime.model_spec import INPUT_NAME, ModelSpec

BENCH_CATEGORY = "chair"
#: A chair-like spread of canonical keypoints (canonical units, largest side 1): the bench template.
BENCH_KEYPOINTS = np.array(
    [
        [-0.4, -0.4, -0.5],
        [0.4, -0.4, -0.5],
        [0.4, 0.4, -0.5],
        [-0.4, 0.4, -0.5],
        [-0.4, -0.4, 0.0],
        [0.4, -0.4, 0.0],
        [0.4, 0.4, 0.0],
        [-0.4, 0.4, 0.0],
        [-0.4, 0.4, 0.5],
        [0.4, 0.4, 0.5],
    ]
)


def bench_templates() -> dict:
    """The templates JSON object of the bench models (``keypoint_ids.templates_from_json`` format)."""
    names = [f"kp{i}" for i in range(len(BENCH_KEYPOINTS))]
    return {"categories": {BENCH_CATEGORY: {"names": names, "points": BENCH_KEYPOINTS.tolist()}}}


CELLS_PER_CROP = 8  # colour cells across a crop of the smooth noise below


def random_crops(count: int, size: int, seed: int) -> np.ndarray:
    """(count, size, size, 3) uint8 RGB crops of smooth colour noise (image-like, not white noise):
    ``CELLS_PER_CROP`` random colour cells per side, bicubically interpolated."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (count, CELLS_PER_CROP, CELLS_PER_CROP, 3), dtype=np.uint8)
    return np.stack([cv2.resize(c, (size, size), interpolation=cv2.INTER_CUBIC) for c in coarse])


def image_like(height: int, width: int, seed: int, cell_px: float = 25.0) -> np.ndarray:
    """(height, width, 3) uint8 RGB image of the same smooth noise with ``cell_px`` image pixels per cell,
    so that a crop of about ``CELLS_PER_CROP * cell_px`` pixels looks like a ``random_crops`` crop."""
    rng = np.random.default_rng(seed)
    cells = (max(1, round(height / cell_px)), max(1, round(width / cell_px)))
    coarse = rng.integers(0, 256, (*cells, 3), dtype=np.uint8)
    return cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)


class NoiseCalibrationReader(CalibrationDataReader):
    """Calibration batches of normalised ``random_crops`` (float32 (N, 3, S, S)) for the static INT8 model."""

    def __init__(self, spec: ModelSpec, batches: int, batch_size: int, seed: int = 0):
        self._batches = [
            spec.normalize(random_crops(batch_size, spec.input_size, seed + i)) for i in range(batches)
        ]
        self._position = 0

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self._position >= len(self._batches):
            return None
        self._position += 1
        return {INPUT_NAME: self._batches[self._position - 1]}

    def rewind(self) -> None:
        self._position = 0


@contextmanager
def _quiet_root_logger():
    """onnxruntime.quantization logs a warning per batch-norm weight through the root logger: noise here."""
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        yield
    finally:
        root.setLevel(level)


def calibrate_starmap_head(model, spec: ModelSpec, seed: int, crops: int = 4, top: float = 1.0,
                           twelfth: float = 0.3) -> tuple[float, float]:
    """Rescale the last stack's starmap output channel as a * x + b (its 1x1 head filter and bias) so that
    the median highest peak over ``crops`` noise crops maps to ``top`` and the 12th highest to ``twelfth``;
    returns (a, b). ``model`` is a network of ``training.model`` in eval mode, ``spec`` its ModelSpec."""
    import torch

    from starmap_ros.core.decode import find_peaks

    x = torch.from_numpy(spec.normalize(random_crops(crops, spec.input_size, seed + 1000)))
    with torch.inference_mode():
        starmaps = model(x)[-1][:, 0].numpy()
    peaks = [find_peaks(m, -1e30)[2] for m in starmaps]
    high = float(np.median([p[0] for p in peaks]))
    low = float(np.median([p[min(11, len(p) - 1)] for p in peaks]))
    a = (top - twelfth) / max(high - low, 1e-6)
    b = top - a * high
    head = model.heads[-1]
    with torch.no_grad():
        head.weight[0] *= a
        head.bias[0] = a * head.bias[0] + b
    return a, b


@dataclass(frozen=True)
class BenchModel:
    """One preset ready to time: the torch module (eval mode), its FP32 ONNX file, its INT8 ONNX file."""

    preset: str
    config: object  # training.model.ModelConfig
    torch_model: object  # the network (training.model.build_model), eval mode
    spec: ModelSpec  # what both ONNX files carry as metadata
    fp32_path: Path
    int8_path: Path | None
    torch_gflop: float  # convolution GFLOP per crop counted by torch hooks (training.model.count_flops)

    @property
    def input_size(self) -> int:
        return int(self.config.input_size)

    @property
    def output_size(self) -> int:
        return int(self.config.output_size)


def build_model(
    preset: str,
    folder: Path,
    seed: int = 0,
    int8: bool = True,
    calibration_batches: int = 2,
    calibration_batch_size: int = 4,
) -> BenchModel:
    """Build ``preset`` with weights seeded by ``seed``, export it to ``folder/<preset>.onnx`` and (with
    ``int8``) quantise it to ``folder/<preset>_int8.onnx`` (per-channel INT8 weights, UINT8 activations, the
    output heads in float: ``training.quantize.quantize_model``)."""
    import torch

    from training.export import export_onnx
    from training.model import build_model, count_flops, spec_for
    from training.presets import get_preset
    from training.quantize import quantize_model

    config = get_preset(preset)
    torch.manual_seed(seed)
    model = build_model(config).eval()
    spec = spec_for(config, {"preset": preset, "weights": f"random seed {seed}"}, bench_templates())
    calibrate_starmap_head(model, spec, seed)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fp32 = folder / f"{preset}.onnx"
    export_onnx(model, str(fp32), spec)
    int8_path = None
    if int8:
        int8_path = folder / f"{preset}_int8.onnx"
        reader = NoiseCalibrationReader(spec, calibration_batches, calibration_batch_size, seed)
        with _quiet_root_logger():
            quantize_model(str(fp32), str(int8_path), reader)
    return BenchModel(preset, config, model, spec, fp32, int8_path, count_flops(model) / 1e9)
