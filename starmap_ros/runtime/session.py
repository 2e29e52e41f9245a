"""The ONNX Runtime session that runs a StarMap model: loading, interface checks, batching and timing.

The model takes ``image`` float32 (N, 3, S, S) (normalised RGB crops, ``ModelSpec.normalize``) and returns
``starmap`` float32 (N, 5, G, G) (the channel layout of ``starmap_ros.core.decode``). Its ONNX metadata carries the
``ModelSpec`` (input and output sizes, normalisation, category templates). Everything that can be wrong with a
model file is reported as ``ModelLoadError`` with the path and what to change, at load time rather than at the
first frame.

Threads: ``threads`` intra-op threads, one inter-op thread, sequential execution and no spinning, so an idle
node does not burn a core waiting for work. ONNX Runtime releases the GIL in ``run``, so other Python threads
(the ROS executor's) keep running during inference.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from starmap_ros.core.decode import NUM_CHANNELS
from starmap_ros.runtime.model_spec import INPUT_NAME, OUTPUT_NAME, ModelSpec


class ModelLoadError(RuntimeError):
    """The model file is missing, not ONNX, or does not have the StarMap interface."""


@dataclass(frozen=True)
class InferenceTiming:
    """Model timing in milliseconds over the calls of ``StarMapSession.run`` (the warm-up excluded)."""

    last_ms: float
    mean_ms: float
    calls: int
    last_batch: int


def _is_fixed(dim) -> bool:
    return isinstance(dim, int) and dim > 0


def _check_dims(kind: str, name: str, shape, expected: tuple, path: Path) -> int | None:
    """Check an ONNX tensor shape against ``expected`` (None = any); returns the fixed batch size or None."""
    if len(shape) != 4:
        raise ModelLoadError(f"model {path}: {kind} '{name}' must be 4-D {expected}, got shape {shape}")
    for axis, (dim, want) in enumerate(zip(shape[1:], expected[1:]), start=1):
        if want is not None and _is_fixed(dim) and dim != want:
            raise ModelLoadError(f"model {path}: {kind} '{name}' axis {axis} is {dim}, expected {want} "
                                 f"(shape {shape}, expected {expected} from the model's metadata)")
    return int(shape[0]) if _is_fixed(shape[0]) else None


def _session_options(threads: int, spinning: bool = False):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    # Spinning threads keep a core busy between frames; a perception node mostly waits.
    spin = "1" if spinning else "0"
    options.add_session_config_entry("session.intra_op.allow_spinning", spin)
    options.add_session_config_entry("session.inter_op.allow_spinning", spin)
    options.log_severity_level = 3
    return options


def _open_session(path: Path, threads: int, spinning: bool = False):
    import onnxruntime as ort

    if not path.is_file():
        raise ModelLoadError(f"model file not found: {path} (set the model_path parameter / --model to an "
                             f"exported StarMap .onnx file)")
    try:
        return ort.InferenceSession(str(path), sess_options=_session_options(threads, spinning),
                                    providers=["CPUExecutionProvider"])
    except Exception as error:  # onnxruntime raises its own exception types for bad protobufs and graphs
        raise ModelLoadError(f"model file {path} could not be loaded as an ONNX model: {error}") from error


def _spec_from_session(session, path: Path) -> ModelSpec:
    metadata = dict(session.get_modelmeta().custom_metadata_map)
    try:
        return ModelSpec.from_metadata(metadata)
    except (KeyError, ValueError, TypeError) as error:
        raise ModelLoadError(f"model {path} lacks valid StarMap metadata ({error}); export it with "
                             f"training.export, which writes ModelSpec.to_metadata(). Keys found: "
                             f"{sorted(metadata)}") from error


class StarMapSession:
    """A loaded StarMap ONNX model.

    model_path: the .onnx file. threads: intra-op threads (>= 1). spinning: let ONNX Runtime's threads spin
    between operators (lower latency on a quiet machine, a busy core while they spin; off by default, see the
    module docstring and BENCHMARKS.md). warmup: run one zero crop at load so the
    first frame is not slow and a broken graph (or one that outputs NaN / inf) fails here. ``spec`` is the
    model's ``ModelSpec``.
    """

    def __init__(self, model_path, threads: int = 2, warmup: bool = True, spinning: bool = False):
        if int(threads) < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        self.path = Path(model_path)
        self._session = _open_session(self.path, int(threads), bool(spinning))
        self.spec = _spec_from_session(self._session, self.path)
        self.fixed_batch = self._check_interface()
        self._total_ms = 0.0
        self._last_ms = 0.0
        self._calls = 0
        self._last_batch = 0
        if warmup:
            self._warm_up()

    @property
    def input_size(self) -> int:
        """Crop side S in pixels."""
        return int(self.spec.input_size)

    @property
    def output_size(self) -> int:
        """Output grid side G in cells."""
        return int(self.spec.output_size)

    def _check_interface(self) -> int | None:
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        names_in, names_out = [i.name for i in inputs], [o.name for o in outputs]
        if names_in != [INPUT_NAME]:
            raise ModelLoadError(f"model {self.path}: expected one input named '{INPUT_NAME}', "
                                 f"got {names_in}")
        if OUTPUT_NAME not in names_out:
            raise ModelLoadError(f"model {self.path}: expected an output named '{OUTPUT_NAME}', "
                                 f"got {names_out}")
        if inputs[0].type != "tensor(float)":
            raise ModelLoadError(f"model {self.path}: input '{INPUT_NAME}' must be float32, "
                                 f"got {inputs[0].type}")
        s, g = self.input_size, self.output_size
        batch_in = _check_dims("input", INPUT_NAME, inputs[0].shape, (None, 3, s, s), self.path)
        output = outputs[names_out.index(OUTPUT_NAME)]
        batch_out = _check_dims("output", OUTPUT_NAME, output.shape, (None, NUM_CHANNELS, g, g), self.path)
        if batch_in is not None and batch_out is not None and batch_in != batch_out:
            raise ModelLoadError(f"model {self.path}: input batch {batch_in} differs from output batch "
                                 f"{batch_out}")
        return batch_in if batch_in is not None else batch_out

    def _warm_up(self) -> None:
        batch = self.fixed_batch or 1
        zeros = np.zeros((batch, 3, self.input_size, self.input_size), dtype=np.float32)
        try:
            out = self._run_raw(zeros)
        except Exception as error:
            raise ModelLoadError(f"model {self.path}: the warm-up run failed: {error}") from error
        expected = (batch, NUM_CHANNELS, self.output_size, self.output_size)
        if out.shape != expected:
            raise ModelLoadError(f"model {self.path}: output shape {out.shape} differs from {expected} "
                                 f"(the metadata's output_size does not match the graph)")
        if not np.all(np.isfinite(out)):
            raise ModelLoadError(f"model {self.path}: the warm-up run on a blank crop produced NaN or inf "
                                 f"values; the model is broken (re-export it; check quantisation and the "
                                 f"export's opset)")

    def _run_raw(self, batch: np.ndarray) -> np.ndarray:
        return self._session.run([OUTPUT_NAME], {INPUT_NAME: batch})[0]

    def run(self, batch: np.ndarray) -> np.ndarray:
        """Run normalised crops float32 (N, 3, S, S) -> float32 (N, 5, G, G), all in one call where the model
        has a dynamic batch axis (in chunks of its fixed batch size otherwise). N = 0 returns (0, 5, G, G)."""
        s, g = self.input_size, self.output_size
        x = np.asarray(batch)
        if x.ndim != 4 or x.shape[1:] != (3, s, s):
            raise ValueError(f"StarMapSession.run: batch must be (N, 3, {s}, {s}), got shape {x.shape}")
        x = np.ascontiguousarray(x, dtype=np.float32)
        n = x.shape[0]
        if n == 0:
            return np.zeros((0, NUM_CHANNELS, g, g), dtype=np.float32)
        start = time.perf_counter()
        out = self._run_raw(x) if self.fixed_batch is None else self._run_chunked(x)
        self._record((time.perf_counter() - start) * 1000.0, n)
        return np.asarray(out, dtype=np.float32)

    def _run_chunked(self, x: np.ndarray) -> np.ndarray:
        size = int(self.fixed_batch)
        parts = []
        for begin in range(0, x.shape[0], size):
            chunk = x[begin:begin + size]
            used = chunk.shape[0]
            if used < size:  # pad the last chunk up to the graph's fixed batch
                pad = np.zeros((size - used,) + chunk.shape[1:], dtype=np.float32)
                chunk = np.concatenate([chunk, pad])
            parts.append(self._run_raw(chunk)[:used])
        return np.concatenate(parts)

    def _record(self, elapsed_ms: float, batch: int) -> None:
        self._last_ms = elapsed_ms
        self._total_ms += elapsed_ms
        self._calls += 1
        self._last_batch = batch

    @property
    def timing(self) -> InferenceTiming:
        """Timing of the ``run`` calls so far (milliseconds)."""
        mean = self._total_ms / self._calls if self._calls else 0.0
        return InferenceTiming(self._last_ms, mean, self._calls, self._last_batch)
