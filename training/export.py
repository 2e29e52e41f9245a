"""Export a training checkpoint to ONNX with a self-describing ``starmap.*`` metadata block.

``python -m training.export --checkpoint runs/x/last.pt --out runs/x/model.onnx`` writes the last stack's
output only: input ``image`` float32 (N, 3, S, S) normalised RGB, output ``starmap`` float32 (N, 5, G, G),
N dynamic. The TorchScript exporter (``dynamo=False``, opset 17) is used; it needs no extra packages. The
metadata (``starmap_ros.runtime.model_spec.ModelSpec``) carries input and output size, the normalisation, the
channel layout, the training config JSON (model, loss and CLI settings, progress, last validation figures) and the
category templates JSON (``templates.json`` of the data cache) for keypoint ids. ``spec_for_checkpoint``
builds that spec (through ``training.model.spec_for`` and ``ModelSpec.for_model``, the one spec builder), so
evaluating a checkpoint with torch sees the same spec as its exported model.
"""

from __future__ import annotations

import argparse
import json
import os
import warnings
from dataclasses import replace
from typing import Any

import numpy as np
import onnx
import torch
from torch import nn

from starmap_ros.core.keypoint_ids import load_templates, templates_to_json
from starmap_ros.core.symmetry import Symmetry
from starmap_ros.runtime.model_spec import INPUT_NAME, OUTPUT_NAME, ModelSpec
from training.checkpoint import load_checkpoint, model_from_checkpoint
from training.model import LastStack, config_from_dict, spec_for
from training.synthetic.categories import CATEGORY_SYMMETRY

DEFAULT_OPSET = 17


def templates_for(checkpoint: dict[str, Any], templates_path: str | None) -> dict[str, Any]:
    """The templates JSON object: from ``templates_path``, else ``templates.json`` of the training cache."""
    if templates_path is None:
        data = checkpoint.get("train_config", {}).get("data")
        candidate = os.path.join(data, "templates.json") if data else None
        if candidate is None or not os.path.isfile(candidate):
            raise ValueError(
                f"no templates: the checkpoint's data cache {data!r} has no templates.json; pass --templates "
                "PATH (or --no-templates for a model without keypoint ids)"
            )
        templates_path = candidate
    return templates_to_json(load_templates(templates_path))


def export_config(checkpoint: dict[str, Any]) -> dict[str, Any]:
    """What a model's ``config`` metadata carries: the checkpoint's model, loss and training configs, progress
    and last validation figures."""
    keys = ("model_config", "loss_config", "train_config", "progress", "metrics")
    return {k: checkpoint.get(k, {}) for k in keys}


def spec_for_checkpoint(checkpoint: dict[str, Any], templates: dict[str, Any] | None = None) -> ModelSpec:
    """The ``ModelSpec`` of a checkpoint's network: sizes from its ``model_config``, ``export_config`` as the
    config, ``templates`` (a templates JSON object, None: no categories). Export writes it into the ONNX file;
    evaluating a checkpoint with torch uses the same spec."""
    return spec_for(config_from_dict(checkpoint["model_config"]), export_config(checkpoint), templates)


def with_symmetries(spec: ModelSpec, symmetries: dict[str, str] | None = None) -> ModelSpec:
    """``spec`` with the per-category symmetry table (default ``CATEGORY_SYMMETRY``) as ``starmap.symmetries``:
    the runtime then publishes one representative orientation for those categories (``runtime.pipeline``)."""
    table = dict(CATEGORY_SYMMETRY if symmetries is None else symmetries)
    for text in table.values():
        Symmetry.from_text(text)  # raises ValueError naming the bad text
    return replace(spec, symmetries_json=json.dumps(table, sort_keys=True, separators=(",", ":")))


def export_onnx(model: nn.Module, path: str, spec: ModelSpec, opset: int = DEFAULT_OPSET) -> None:
    """Write ``model``'s last stack (in eval mode) to ``path``, dynamic batch axis, ``spec`` as metadata.

    The model's own train/eval mode is restored afterwards.
    """
    if opset < 17:
        raise ValueError(f"opset {opset}: the runtime contract needs opset >= 17")
    was_training = model.training
    wrapper = LastStack(model).eval()  # the exporter restores the top module's mode recursively afterwards
    size = model.config.input_size
    example = torch.zeros(2, 3, size, size)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    # The TorchScript exporter is deprecated in favour of dynamo, which needs onnxscript; its warnings are noise.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            wrapper,
            (example,),
            path,
            dynamo=False,
            opset_version=opset,
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
        )
    model.train(was_training)
    set_metadata(path, spec.to_metadata())


def set_metadata(path: str, metadata: dict[str, str]) -> None:
    """Replace the model's ``metadata_props`` entries of the given keys (others are kept)."""
    proto = onnx.load(path)
    kept = [p for p in proto.metadata_props if p.key not in metadata]
    del proto.metadata_props[:]
    proto.metadata_props.extend(kept)
    for key, value in metadata.items():
        proto.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(proto)
    onnx.save(proto, path)


def read_metadata(path: str) -> dict[str, str]:
    return {p.key: p.value for p in onnx.load(path, load_external_data=False).metadata_props}


def parity(model: nn.Module, path: str, batch_sizes: tuple[int, ...] = (1, 3), seed: int = 0) -> float:
    """Max abs difference between torch (last stack, eval) and ONNX Runtime on random inputs."""
    import onnxruntime as ort

    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    size = model.config.input_size
    rng = np.random.default_rng(seed)
    worst = 0.0
    model.eval()
    for n in batch_sizes:
        x = rng.standard_normal((n, 3, size, size)).astype(np.float32)
        with torch.no_grad():
            expected = model(torch.from_numpy(x))[-1].numpy()
        got = session.run([OUTPUT_NAME], {INPUT_NAME: x})[0]
        worst = max(worst, float(np.max(np.abs(got - expected))))
    return worst


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m training.export", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="checkpoint .pt written by training.train")
    p.add_argument("--out", required=True, help="ONNX file to write, e.g. runs/x/model.onnx")
    p.add_argument("--templates", default=None, help="templates.json (default: the training cache's)")
    p.add_argument("--no-templates", action="store_true", help="export without category templates")
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET, help="ONNX opset (>= 17)")
    p.add_argument("--skip-parity", action="store_true", help="skip the torch vs ONNX Runtime check")
    p.add_argument("--symmetries", action="store_true",
                   help="write the per-category symmetry table (starmap.symmetries): the runtime then publishes one "
                        "representative orientation for symmetric categories (default: off, raw estimates)")
    args = p.parse_args(argv)
    checkpoint = load_checkpoint(args.checkpoint)
    model = model_from_checkpoint(checkpoint)
    templates = None if args.no_templates else templates_for(checkpoint, args.templates)
    spec = spec_for_checkpoint(checkpoint, templates)
    export_onnx(model, args.out, with_symmetries(spec) if args.symmetries else spec, args.opset)
    report = {"out": args.out, "bytes": os.path.getsize(args.out)}
    if not args.skip_parity:
        report["max_abs_diff"] = parity(model, args.out)
        if report["max_abs_diff"] > 1e-4:
            raise SystemExit(f"export parity failed: max abs diff {report['max_abs_diff']:.3g} > 1e-4")
    print(json.dumps(report))


if __name__ == "__main__":
    main()
