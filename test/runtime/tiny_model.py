"""Small ONNX models with the StarMap interface, built with the ``onnx`` helper API (no torch).

``build_tiny_model`` writes a model whose output is a known function of its input, so tests can compute the
expected output in numpy (``tiny_model_reference``): the normalised crop (N, 3, S, S) is average-pooled to
the output grid (N, 3, G, G) and mixed per cell by a 1x1 convolution (5 x 3 weights + 5 biases) into the five
StarMap channels. With the default weights channel 0 (the starmap) is the pooled red channel, so bright red
blobs in an image become keypoint peaks.

``build_conv_model`` writes a heavier random-weight convolution stack of the same interface for latency
measurements (no meaningful output).

Run as a script to write either model to a file, and optionally time the pipeline on it:
``python -m test.runtime.tiny_model OUT.onnx [--conv] [--bench 1 8]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from onnx import TensorProto, helper, numpy_helper

from starmap_ros.runtime.model_spec import INPUT_NAME, OUTPUT_NAME, ModelSpec
from starmap_ros.tools.tiny_model import BOX_TEMPLATES, MIX_WEIGHTS, finish_model, pooled_model, save_model

#: Default 1x1 mixing: starmap = pooled red; canview = (red, green, blue) scaled; depth = green - blue.
DEFAULT_WEIGHTS = MIX_WEIGHTS
DEFAULT_BIAS = np.zeros(5, dtype=np.float32)
#: A category template so keypoint ids can be assigned ("box": the 8 corners of the unit cube / 2).
BOX_TEMPLATE = BOX_TEMPLATES


def _io(batch, channels: int, size: int, name: str):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, [batch, channels, size, size])


def build_tiny_model(path, input_size: int = 64, output_size: int = 16, weights=None, bias=None,
                     batch="N", templates: dict | None = None, with_metadata: bool = True,
                     input_name: str = INPUT_NAME, output_name: str = OUTPUT_NAME,
                     metadata_output_size: int | None = None, extra_metadata: dict | None = None) -> Path:
    """Write the pooled-1x1 model (``starmap_ros.tools.tiny_model.pooled_model``) to ``path``; returns the path.

    batch: "N" (dynamic batch) or an int (fixed). The other arguments exist to build broken models for the
    loader's tests: other tensor names, no metadata, or metadata that disagrees with the graph.
    """
    if input_size % output_size:
        raise ValueError(f"input_size {input_size} must be a multiple of output_size {output_size}")
    metadata = {}
    if with_metadata:
        spec = ModelSpec(input_size=input_size, output_size=metadata_output_size or output_size,
                         config_json=json.dumps({"preset": "tiny-test"}),
                         templates_json=json.dumps(BOX_TEMPLATE if templates is None else templates))
        metadata = dict(spec.to_metadata())
    metadata.update(extra_metadata or {})
    model = pooled_model(input_size, output_size, weights, bias, batch, input_name, output_name, metadata)
    return save_model(model, path)


def tiny_model_reference(batch: np.ndarray, output_size: int = 16, weights=None, bias=None) -> np.ndarray:
    """numpy reference of the tiny model: float32 (N, 3, S, S) -> (N, 5, G, G)."""
    x = np.asarray(batch, dtype=np.float64)
    n, _, s, _ = x.shape
    k = s // output_size
    pooled = x.reshape(n, 3, output_size, k, output_size, k).mean(axis=(3, 5))
    w = np.asarray(DEFAULT_WEIGHTS if weights is None else weights, dtype=np.float64).reshape(5, 3)
    b = np.asarray(DEFAULT_BIAS if bias is None else bias, dtype=np.float64).reshape(5)
    return (np.einsum("oc,nchw->nohw", w, pooled) + b[None, :, None, None]).astype(np.float32)


def _conv(name: str, inp: str, out: str, cin: int, cout: int, k: int, stride: int, rng) -> tuple[list, list]:
    w = (rng.standard_normal((cout, cin, k, k)) * np.sqrt(2.0 / (cin * k * k))).astype(np.float32)
    b = np.zeros(cout, dtype=np.float32)
    node = helper.make_node("Conv", [inp, name + "_w", name + "_b"], [out], kernel_shape=[k, k],
                            strides=[stride, stride], pads=[k // 2] * 4)
    return [node], [numpy_helper.from_array(w, name + "_w"), numpy_helper.from_array(b, name + "_b")]


def build_conv_model(path, input_size: int = 256, output_size: int = 64, width: int = 128, depth: int = 4,
                     seed: int = 0) -> Path:
    """Write a random-weight conv stack (stride-2 stem to the output grid, ``depth`` 3x3 ``width``-channel
    convolutions with ReLU, a 1x1 head to 5 channels) with the StarMap interface, for timing only."""
    if input_size != 4 * output_size:
        raise ValueError("build_conv_model needs input_size == 4 * output_size (two stride-2 stem layers)")
    rng = np.random.default_rng(seed)
    layers = [("stem1", 3, width // 2, 7, 2), ("stem2", width // 2, width, 3, 2)]
    layers += [(f"body{i}", width, width, 3, 1) for i in range(depth)]
    nodes, inits, current = [], [], INPUT_NAME
    for name, cin, cout, k, stride in layers:
        conv_nodes, conv_inits = _conv(name, current, name, cin, cout, k, stride, rng)
        nodes += conv_nodes + [helper.make_node("Relu", [name], [name + "_relu"])]
        inits += conv_inits
        current = name + "_relu"
    head_nodes, head_inits = _conv("head", current, OUTPUT_NAME, width, 5, 1, 1, rng)
    nodes += head_nodes
    inits += head_inits
    graph = helper.make_graph(nodes, "starmap_conv", [_io("N", 3, input_size, INPUT_NAME)],
                              [_io("N", 5, output_size, OUTPUT_NAME)], initializer=inits)
    spec = ModelSpec(input_size=input_size, output_size=output_size,
                     config_json=json.dumps({"preset": f"conv-{width}x{depth}"}),
                     templates_json=json.dumps(BOX_TEMPLATE))
    return save_model(finish_model(graph, spec.to_metadata()), path)


def conv_model_gflops(input_size: int = 256, output_size: int = 64, width: int = 128, depth: int = 4
                      ) -> float:
    """Multiply-adds x 2 of one crop through ``build_conv_model``'s graph, in GFLOP."""
    half = input_size // 2
    flops = half * half * 3 * (width // 2) * 49 + output_size ** 2 * (width // 2) * width * 9
    flops += depth * output_size ** 2 * width * width * 9 + output_size ** 2 * width * 5
    return 2.0 * flops / 1e9


def benchmark(model_path, objects: int, repeats: int = 20, threads: int = 2, seed: int = 0) -> dict:
    """Median milliseconds of one 640x480 frame with ``objects`` boxes through StarMapPipeline.process (crop,
    model, decode) and the output messages (keypoint cloud, PoseArray, PoseStamped)."""
    from std_msgs.msg import Header

    from starmap_ros.ros.result_messages import (
        PinholeCamera,
        keypoints_message,
        pose_array_message,
        pose_stamped_messages,
    )
    from starmap_ros.runtime.pipeline import StarMapPipeline
    from starmap_ros.runtime.session import StarMapSession

    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    corners = rng.uniform([0, 0], [520, 360], (objects, 2))
    boxes = np.hstack([corners, corners + rng.uniform(60, 120, (objects, 2))])
    pipeline = StarMapPipeline(StarMapSession(model_path, threads=threads))
    camera, header = PinholeCamera.assumed(image.shape), Header(frame_id="camera_optical_frame")
    rows = []
    for _ in range(repeats + 2):
        start = time.perf_counter()
        frame = pipeline.process(image, boxes)
        keypoints_message(frame, header)
        pose_array_message(frame, header, camera)
        pose_stamped_messages(frame, header, camera)
        total = (time.perf_counter() - start) * 1e3
        t = frame.timing
        rows.append((total, t.crop_ms, t.model_ms, t.decode_ms, total - t.total_ms))
    median = np.median(np.array(rows[2:]), axis=0)
    keys = ("total_ms", "crop_ms", "model_ms", "decode_ms", "messages_ms")
    return dict(zip(keys, median.tolist()), keypoints=sum(o.num_keypoints for o in frame.objects))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Write a small StarMap-interface ONNX model for tests, or "
                                                 "time the pipeline on one.")
    parser.add_argument("output", type=Path, help="path of the .onnx file to write (or to time with --bench)")
    parser.add_argument("--conv", action="store_true", help="write the heavier random conv stack instead")
    parser.add_argument("--input-size", type=int, default=None, help="crop side S in px (64 tiny, 256 conv)")
    parser.add_argument("--width", type=int, default=128, help="conv stack: channels per layer")
    parser.add_argument("--depth", type=int, default=4, help="conv stack: 3x3 layers at the output grid")
    parser.add_argument("--bench", type=int, nargs="*", default=None, metavar="OBJECTS",
                        help="after writing, time one 640x480 frame with each number of objects")
    parser.add_argument("--threads", type=int, default=2, help="ONNX Runtime intra-op threads for --bench")
    parser.add_argument("--repeats", type=int, default=20, help="timed frames per --bench setting")
    args = parser.parse_args(argv)
    if args.conv:
        size = args.input_size or 256
        build_conv_model(args.output, size, size // 4, args.width, args.depth)
        print(f"wrote {args.output}: conv {args.width}x{args.depth}, "
              f"{conv_model_gflops(size, size // 4, args.width, args.depth):.2f} GFLOP per crop")
    else:
        size = args.input_size or 64
        build_tiny_model(args.output, size, size // 4)
        print(f"wrote {args.output}: tiny pooled-1x1 model, input {size}")
    for objects in args.bench or []:
        figures = benchmark(args.output, objects, args.repeats, args.threads)
        share = figures["model_ms"] / figures["total_ms"]
        parts = [f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in figures.items()]
        print(f"{objects} object(s): " + ", ".join(parts) + f", model share {share:.0%}")


if __name__ == "__main__":
    main()
