"""The roofline ratio: the model's achieved GFLOP/s against this machine's measured matrix-multiply peak.

- FP32 peak: ``torch.mm`` of square float32 matrices on ``threads`` threads (MKL), the best median over the
  sizes tried; numpy's ``@`` (its own BLAS, all CPUs) is reported beside it as a cross-check.
- INT8 peak: ONNX Runtime's ``MatMulInteger`` (uint8 x int8 -> int32, the kernels a QDQ model's convolutions
  run on) of square matrices, in GOP/s (1 multiply-add = 2 operations).
- The model's work: 2 x multiply-adds of every Conv, MatMul and Gemm node, read from the ONNX graph after
  shape inference at batch 1 (``onnx_gflop``); it agrees with the torch-hook count of ``training.hourglass``.
  Batch norm, ReLU, pooling, up-sampling and additions are left out (well under 1 % here).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper, shape_inference

from bench.timing import measure_interleaved, summarize


def _dims(value_info) -> list[int]:
    return [d.dim_value for d in value_info.type.tensor_type.shape.dim]


def _with_batch_one(model: onnx.ModelProto) -> onnx.ModelProto:
    """A copy of ``model`` with every graph input's first (batch) axis fixed to 1, shapes inferred."""
    fixed = onnx.ModelProto()
    fixed.CopyFrom(model)
    for graph_input in fixed.graph.input:
        dims = graph_input.type.tensor_type.shape.dim
        if dims:
            dims[0].Clear()
            dims[0].dim_value = 1
    return shape_inference.infer_shapes(fixed)


def _constant_folded(path) -> onnx.ModelProto:
    """The model after ONNX Runtime's basic optimisations (constant folding) with the batch fixed to 1: shapes
    that depend on computed values (a "same" padding built from Shape / Concat nodes) become inferable."""
    import onnxruntime as ort

    with tempfile.TemporaryDirectory() as tmp:
        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
        options.optimized_model_filepath = str(Path(tmp) / "folded.onnx")
        source = onnx.load(str(path), load_external_data=False)
        for graph_input in source.graph.input:
            dims = graph_input.type.tensor_type.shape.dim
            if dims and dims[0].dim_param:
                options.add_free_dimension_override_by_name(dims[0].dim_param, 1)
        ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        return onnx.load(options.optimized_model_filepath)


def onnx_gflop(path) -> float:
    """GFLOP of one crop through the ONNX model at ``path`` (Conv, MatMul and Gemm nodes; 2 FLOP per MAC).

    Weights may be initializers or come through DequantizeLinear nodes (QDQ models); their shapes are read
    from the inferred value infos either way. Where shapes stay unknown, the model is constant-folded first.
    """
    try:
        return _gflop(_with_batch_one(onnx.load(str(path), load_external_data=False)))
    except ValueError:
        return _gflop(_with_batch_one(_constant_folded(path)))


def _gflop(model: onnx.ModelProto) -> float:
    shapes = {
        vi.name: _dims(vi)
        for vi in list(model.graph.value_info) + list(model.graph.output) + list(model.graph.input)
    }
    shapes.update({init.name: list(init.dims) for init in model.graph.initializer})
    total = 0
    for node in model.graph.node:
        if node.op_type not in ("Conv", "MatMul", "Gemm"):
            continue
        out_shape, w_shape = shapes.get(node.output[0]), shapes.get(node.input[1])
        if not out_shape or not w_shape or 0 in out_shape or 0 in w_shape:
            raise ValueError(
                f"onnx_gflop: shapes of node {node.name!r} ({node.op_type}) are unknown after "
                f"shape inference; export with static spatial sizes"
            )
        if node.op_type == "Conv":
            macs_per_output = int(np.prod(w_shape[1:]))  # (Cin / groups) * kh * kw
        else:
            macs_per_output = (
                w_shape[0] if node.op_type == "MatMul" else int(np.prod(w_shape)) // out_shape[-1]
            )
        total += 2 * int(np.prod(out_shape)) * macs_per_output
    return total / 1e9


def fp32_matmul_peak(threads: int, sizes=(1024, 2048), repeats: int = 10) -> dict:
    """Measured FP32 matmul GFLOP/s: torch.mm on ``threads`` threads per size, numpy per size, and the peak:
    the best median over the sizes, of torch and (only where ``threads`` is every CPU this process may use,
    which numpy's BLAS uses) of numpy."""
    import torch

    torch.set_num_threads(int(threads))
    rng = np.random.default_rng(0)
    result = {"torch": {}, "numpy": {}}
    for n in sizes:
        a, b = (rng.standard_normal((n, n)).astype(np.float32) for _ in range(2))
        ta, tb = torch.from_numpy(a), torch.from_numpy(b)
        cases = {"torch": lambda x=ta, y=tb: torch.mm(x, y), "numpy": lambda x=a, y=b: x @ y}
        times = measure_interleaved(cases, repeats)
        flop = 2.0 * n**3
        for lib, values in times.items():
            stats = summarize(flop / (np.asarray(values) * 1e-3) / 1e9)
            result[lib][int(n)] = stats
    libs = ["torch"] + (["numpy"] if int(threads) == len(os.sched_getaffinity(0)) else [])
    best = max((stats["median"], lib, n) for lib in libs for n, stats in result[lib].items())
    result["peak_gflops"] = best[0]
    name = "torch.mm" if best[1] == "torch" else "numpy @"
    result["peak_source"] = (f"{name} float32 {best[2]}^3, the best median of {' and '.join(libs)} over "
                             f"sizes {', '.join(str(n) for n in sizes)}")
    return result


def _matmul_integer_model(path: Path, n: int, seed: int = 0) -> Path:
    b = np.random.default_rng(seed).integers(-127, 128, (n, n), dtype=np.int8)
    node = helper.make_node("MatMulInteger", ["a", "b"], ["c"])
    graph = helper.make_graph(
        [node],
        "int8_peak",
        [helper.make_tensor_value_info("a", TensorProto.UINT8, [n, n])],
        [helper.make_tensor_value_info("c", TensorProto.INT32, [n, n])],
        initializer=[numpy_helper.from_array(b, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def int8_matmul_peak(threads: int, size: int = 2048, repeats: int = 10) -> dict:
    """Measured INT8 GOP/s of ONNX Runtime's MatMulInteger (uint8 x int8) of ``size`` square matrices."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    with tempfile.TemporaryDirectory() as tmp:
        path = _matmul_integer_model(Path(tmp) / "int8_peak.onnx", size)
        session = ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])
    a = np.random.default_rng(1).integers(0, 256, (size, size), dtype=np.uint8)
    times = measure_interleaved({"int8": lambda: session.run(None, {"a": a})}, repeats)["int8"]
    stats = summarize(2.0 * size**3 / (np.asarray(times) * 1e-3) / 1e9)
    return {
        "size": int(size),
        "gops": stats,
        "peak_gops": stats["median"],
        "peak_source": f"onnxruntime MatMulInteger uint8 x int8, {size}^3",
    }


def roofline_row(gflop_per_crop: float, per_crop_ms: dict, peak: float) -> dict:
    """Achieved GFLOP/s (median, min, max over the latency runs) and its ratio to ``peak`` (medians)."""
    achieved = {
        "median": gflop_per_crop / (per_crop_ms["median"] * 1e-3),
        "min": gflop_per_crop / (per_crop_ms["max"] * 1e-3),
        "max": gflop_per_crop / (per_crop_ms["min"] * 1e-3),
    }
    return {"achieved_gflops": achieved, "peak": peak, "ratio": achieved["median"] / peak}
