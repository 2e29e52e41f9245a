"""Static INT8 quantisation of an exported StarMap model with ``onnxruntime.quantization``.

``python -m training.quantize --model runs/x/model.onnx --data DIR --out runs/x/model_int8.onnx`` calibrates
on crops of the cache's training split (cropped and normalised exactly as the node does) and writes a QDQ
model with per-channel INT8 weights and UINT8 activations. It keeps every stack's final 1x1 output
convolution (the 5-channel heads, whose outputs are decoded as coordinates) in float and carries the
``starmap.*`` metadata over (plus ``starmap.quantization``). Evaluate the result with
``python -m training.evaluate --model``.

UINT8 activations use the U8S8 kernels x86 CPUs run fastest. Measured here (batch 1, 2 threads, random
weights): cpu_small 2.8 ms FP32 vs 3.0 ms INT8, cpu_medium 8.7 vs 5.3 ms, paper 121 vs 57 ms; INT8
activations (S8S8) were slower than FP32 on cpu_small and cpu_medium.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile

import numpy as np
import onnx
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process

from starmap_ros.core.crop import crop_transform_for_box, warp_crop
from starmap_ros.runtime.model_spec import ModelSpec
from training.dataset import load_rgb
from training.export import read_metadata, set_metadata
from training.records import SampleRecord, read_records

ACTIVATION_TYPES = {"uint8": QuantType.QUInt8, "int8": QuantType.QInt8}
CALIBRATION_METHODS = {
    "minmax": CalibrationMethod.MinMax,
    "entropy": CalibrationMethod.Entropy,
    "percentile": CalibrationMethod.Percentile,
}


class CropCalibrationReader(CalibrationDataReader):
    """Feeds batches of normalised crops (N, 3, S, S) float32 of ``records`` to the calibrator."""

    def __init__(
        self,
        records: list[SampleRecord],
        root: str,
        spec: ModelSpec,
        input_name: str,
        batch_size: int = 8,
        crop_scale: float = 1.5,
    ):
        if not records:
            raise ValueError("calibration needs at least one record; the training split is empty")
        self.records, self.root, self.spec = records, root, spec
        self.input_name, self.batch_size, self.crop_scale = input_name, batch_size, crop_scale
        self.position = 0

    def _crop(self, record: SampleRecord) -> np.ndarray:
        path = record.image_path if os.path.isabs(record.image_path) else os.path.join(self.root, record.image_path)
        image = load_rgb(path)
        transform = crop_transform_for_box(record.box, self.spec.input_size, self.crop_scale, image.shape)
        return warp_crop(image, transform)

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self.position >= len(self.records):
            return None
        chunk = self.records[self.position : self.position + self.batch_size]
        self.position += len(chunk)
        return {self.input_name: self.spec.normalize(np.stack([self._crop(r) for r in chunk]))}

    def rewind(self) -> None:
        self.position = 0


def output_conv_nodes(model: onnx.ModelProto, out_channels: int = 5) -> list[str]:
    """Names of the Conv nodes producing the 5-channel stack outputs (1x1 kernels, ``out_channels`` filters)."""
    weights = {init.name: init.dims for init in model.graph.initializer}
    names = []
    for node in model.graph.node:
        if node.op_type != "Conv" or len(node.input) < 2 or node.input[1] not in weights:
            continue
        dims = list(weights[node.input[1]])
        if len(dims) == 4 and dims[0] == out_channels and dims[2:] == [1, 1]:
            names.append(node.name)
    return names


def sample_calibration_records(data: str, count: int, seed: int) -> list[SampleRecord]:
    path = os.path.join(data, "train.jsonl")
    if not os.path.isfile(path):
        raise ValueError(f"--data {data}: no train.jsonl to calibrate on")
    records = read_records(path)
    order = np.random.default_rng(seed).permutation(len(records))[:count]
    return [records[i] for i in order]


def quantize_model(
    model_path: str,
    out_path: str,
    reader: CropCalibrationReader,
    calibration: str = "minmax",
    op_types: tuple[str, ...] | None = None,
    activation_type: str = "uint8",
) -> list[str]:
    """Write the static INT8 QDQ model; returns the names of the output convolutions kept in float.

    ``op_types`` limits the quantised operator types (None: ONNX Runtime's default set). ``activation_type``
    "uint8" (with int8 weights: the U8S8 kernels x86 CPUs run fastest) or "int8".
    """
    if activation_type not in ACTIVATION_TYPES:
        raise ValueError(f"activation type {activation_type!r}: choose one of {sorted(ACTIVATION_TYPES)}")
    if calibration not in CALIBRATION_METHODS:
        raise ValueError(f"calibration method {calibration!r}: choose one of {sorted(CALIBRATION_METHODS)}")
    metadata = read_metadata(model_path)
    with tempfile.TemporaryDirectory() as tmp:
        prepared = os.path.join(tmp, "prepared.onnx")
        quant_pre_process(model_path, prepared, skip_symbolic_shape=True)
        excluded = output_conv_nodes(onnx.load(prepared))
        if not excluded:
            raise ValueError(f"{model_path}: found no 5-channel 1x1 output convolutions to keep in float")
        os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
        quantize_static(
            prepared,
            out_path,
            reader,
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            nodes_to_exclude=excluded,
            calibrate_method=CALIBRATION_METHODS[calibration],
            op_types_to_quantize=list(op_types) if op_types else None,
            activation_type=ACTIVATION_TYPES[activation_type],
            weight_type=QuantType.QInt8,
        )
    metadata["starmap.quantization"] = json.dumps(
        {
            "type": "static-int8-qdq",
            "per_channel": True,
            "calibration": calibration,
            "activations": activation_type,
            "weights": "int8",
            "float_nodes": excluded,
        }
    )
    set_metadata(out_path, metadata)
    return excluded


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m training.quantize", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", required=True, help="FP32 ONNX model written by training.export")
    p.add_argument("--data", required=True, help="data cache whose train split provides calibration crops")
    p.add_argument("--out", required=True, help="INT8 ONNX file to write")
    p.add_argument("--calibration-samples", type=int, default=256, help="training crops used to calibrate")
    p.add_argument(
        "--calibration", default="minmax", choices=sorted(CALIBRATION_METHODS), help="activation range estimator"
    )
    p.add_argument(
        "--activation-type",
        default="uint8",
        choices=sorted(ACTIVATION_TYPES),
        help="activation integer type (uint8: the fast U8S8 kernels on x86; weights are always int8)",
    )
    p.add_argument(
        "--op-types", default=None, help="comma-separated operator types to quantise (default: ONNX Runtime's set)"
    )
    p.add_argument("--batch-size", type=int, default=8, help="crops per calibration batch")
    p.add_argument("--seed", type=int, default=0, help="seed of the calibration sample")
    args = p.parse_args(argv)
    spec = ModelSpec.from_metadata(read_metadata(args.model))
    input_name = onnx.load(args.model).graph.input[0].name
    records = sample_calibration_records(args.data, args.calibration_samples, args.seed)
    reader = CropCalibrationReader(records, args.data, spec, input_name, args.batch_size)
    op_types = tuple(t for t in args.op_types.split(",") if t) if args.op_types else None
    excluded = quantize_model(args.model, args.out, reader, args.calibration, op_types, args.activation_type)
    print(json.dumps({"out": args.out, "bytes": os.path.getsize(args.out), "float_nodes": excluded}))


if __name__ == "__main__":
    main()
