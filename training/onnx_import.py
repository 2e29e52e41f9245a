"""Rebuild a training checkpoint from an exported StarMap ONNX model, to fine-tune the shipped model.

``python -m training.onnx_import --model starmap_ros/models/starmap_default.onnx --data data/synthetic/campaign_dense
--out runs/lite0_d4/last.pt`` writes a ``training.checkpoint`` file (weights, the model / loss / train configs,
progress and last validation figures of the ``starmap.config`` metadata) that ``training.train --init-from``
takes. Checkpoints are never committed, so this is how a fresh machine continues the training chain (or a user
fine-tunes the shipped model on their own data) from the one artefact that ships.

The exporter (TorchScript, eval mode) folds each BatchNorm that follows a convolution into it: the file holds
the folded weight W' = (gamma / sigma) W and bias b' per output channel, not the convolution and the BN's
(gamma, beta, mean, var) apart. The function fixes everything but one scale per channel, so the BN is
re-parameterised: the convolution gets W' / s (no bias) and the BN the running statistics (mu, var) of that
output on ``--data`` images, gamma = s sqrt(var + eps) and beta = s mu + b'. In eval mode that is exactly
W'x + b' (the exported function; checked against ONNX Runtime) for any s. Training is not indifferent to s:
Adam / RMSprop steps are per-parameter, and BN's eps weighs by the input's scale. So s restores the original
scale where a reference knows it: for a Lite0 network trained from the wheel's ImageNet encoder, s =
||W'_c|| / ||W_pretrained,c|| (the campaign's encoder keeps its pretrained weight norms: the rebuilt gammas of
the shipped model come out at 0.92-1.04 x the pretrained ones, 10th-90th percentile over the BNs of their
median ratio: the importer prints it); elsewhere (the decoder's
lateral convolutions, other networks) s makes the output unit-variance. Fine-tuning then starts near where the
original's would, not exactly there (``--freeze-bn`` starts exactly there; docs/ablation.md compares).
BNs the exporter kept (after transposed convolutions) and every other tensor are copied by name.
The run's record (``config.json``, ``summary.json``, logs) is not in the file: the model card reads it from the
chain's committed record (``training.run_record``).
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import nn

from starmap_ros.runtime.model_spec import INPUT_NAME, OUTPUT_NAME
from training.checkpoint import make_checkpoint, save_checkpoint
from training.model import LastStack, build_model, config_from_dict

WRAPPER_PREFIX = "model."  # export wraps the network in LastStack, whose attribute is ``model``
PARITY_TOLERANCE = 1e-4


@dataclass
class FoldedConv:
    """One convolution of the network in execution order, and the BatchNorm that consumes its output (or None)."""

    name: str
    conv: nn.Conv2d
    bn: nn.BatchNorm2d | None


def exported_config(proto: onnx.ModelProto, path: str) -> dict[str, Any]:
    """The ``starmap.config`` metadata (model, loss and train configs, progress, metrics) of an exported model."""
    metadata = {p.key: p.value for p in proto.metadata_props}
    if "starmap.config" not in metadata:
        raise ValueError(f"--model {path}: no starmap.config metadata; export it with python -m training.export")
    config = json.loads(metadata["starmap.config"])
    if not config.get("model_config"):
        raise ValueError(f"--model {path}: its starmap.config has no model_config (exported without a checkpoint)")
    return config


def _forward_with_hooks(model: nn.Module, images: torch.Tensor, handles: list) -> None:
    """One eval-mode forward pass of ``images`` with the hooks of ``handles`` attached; removes them after."""
    try:
        with torch.no_grad():
            model.eval()(images)
    finally:
        for handle in handles:
            handle.remove()


def conv_order(model: nn.Module, example: torch.Tensor) -> list[FoldedConv]:
    """The ``nn.Conv2d`` modules of ``model`` in the order a forward pass runs them, each with the BatchNorm
    that takes its output directly (the pairs the exporter folds)."""
    names = {m: n for n, m in model.named_modules()}
    order: list[FoldedConv] = []
    # id -> (entry, output): holding the output keeps its id from being reused by a later tensor
    by_output: dict[int, tuple[FoldedConv, torch.Tensor]] = {}
    handles = []

    def on_conv(module, inputs, output):
        entry = FoldedConv(names[module], module, None)
        order.append(entry)
        by_output[id(output)] = (entry, output)

    def on_bn(module, inputs):
        found = by_output.get(id(inputs[0]))
        if found is not None and found[1] is inputs[0]:
            found[0].bn = module

    for module in model.modules():
        if type(module) is nn.BatchNorm2d:
            handles.append(module.register_forward_pre_hook(on_bn))
        elif isinstance(module, nn.Conv2d):
            handles.append(module.register_forward_hook(on_conv))
    _forward_with_hooks(model, example, handles)
    return order


def _folded_conv_weights(proto: onnx.ModelProto, named: set[str]) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """(W', b') of the graph's Conv nodes whose weight is not a named network tensor, in graph order."""
    inits = {i.name: i for i in proto.graph.initializer}
    folded = []
    for node in proto.graph.node:
        if node.op_type != "Conv" or node.input[1] in named:
            continue
        if node.input[1] not in inits:
            raise ValueError(f"Conv node {node.name}: its weight {node.input[1]} is not an initializer")
        bias = numpy_helper.to_array(inits[node.input[2]]) if len(node.input) > 2 and node.input[2] else None
        folded.append((numpy_helper.to_array(inits[node.input[1]]), bias))
    return folded


def _copy(target: torch.Tensor, value: np.ndarray, what: str) -> None:
    if tuple(target.shape) != tuple(value.shape):
        raise ValueError(f"{what}: the model file has shape {tuple(value.shape)}, the preset {tuple(target.shape)}; "
                         "the file was not exported from this network")
    with torch.no_grad():
        target.copy_(torch.from_numpy(np.array(value)).to(target.dtype))


def load_named(model: nn.Module, proto: onnx.ModelProto) -> set[str]:
    """Copy every state-dict tensor the file keeps under its own name; returns the initializer names used."""
    inits = {i.name: i for i in proto.graph.initializer}
    state = model.state_dict()
    used = set()
    for key, tensor in state.items():
        name = WRAPPER_PREFIX + key
        if name in inits:
            _copy(tensor, numpy_helper.to_array(inits[name]), name)
            used.add(name)
    return used


def _set_identity(bn: nn.BatchNorm2d, shift: np.ndarray | None) -> None:
    """BN that passes its input through in eval mode, plus ``shift`` (the folded bias b')."""
    with torch.no_grad():
        bn.running_mean.zero_()
        bn.running_var.fill_(1.0 - bn.eps)
        bn.weight.fill_(1.0)
        bn.bias.copy_(torch.zeros_like(bn.bias) if shift is None else torch.from_numpy(np.array(shift)))


def load_folded(order: list[FoldedConv], folded: list[tuple[np.ndarray, np.ndarray | None]],
                named: set[str]) -> list[FoldedConv]:
    """Give each convolution not loaded by name its (W', b'): with a BN after it, W' goes to the convolution and
    b' to the BN's shift (BN as identity for now); returns those with a BN, for ``calibrate_bn``."""
    pending = [e for e in order if WRAPPER_PREFIX + e.name + ".weight" not in named]
    if len(pending) != len(folded):
        raise ValueError(f"the model file has {len(folded)} folded convolutions, the preset {len(pending)}; "
                         "the file was not exported from this network")
    with_bn = []
    for entry, (weight, bias) in zip(pending, folded):
        _copy(entry.conv.weight, weight, f"{entry.name}.weight")
        if entry.bn is None:
            if (bias is None) != (entry.conv.bias is None):
                raise ValueError(f"{entry.name}: bias in the file and in the preset disagree")
            if bias is not None:
                _copy(entry.conv.bias, bias, f"{entry.name}.bias")
            continue
        if entry.conv.bias is not None:
            with torch.no_grad():
                entry.conv.bias.zero_()
        _set_identity(entry.bn, bias)
        with_bn.append(entry)
    return with_bn


def channel_scales(entry: FoldedConv, var: torch.Tensor, reference: dict[str, torch.Tensor]) -> torch.Tensor:
    """Per-channel divisor s of W' (float64, (C,)): with a reference weight of the same name and shape (the
    pretrained encoder's), ||W'_c|| / ||W_ref_c||, so the convolution keeps the reference's weight scale and
    its output about the original BN's input scale (W' = gamma / sigma W); else, or for a zero norm, the output's
    standard deviation ``sqrt(var)`` (unit variance)."""
    unit = torch.where(var > 1e-12, torch.sqrt(var), torch.ones_like(var))
    ref = reference.get(entry.name + ".weight")
    weight = entry.conv.weight.detach().double()
    if ref is None or tuple(ref.shape) != tuple(weight.shape):
        return unit
    folded_norm = weight.flatten(1).norm(dim=1)
    ref_norm = ref.double().flatten(1).norm(dim=1)
    ok = (ref_norm > 1e-12) & (folded_norm > 1e-12)
    return torch.where(ok, folded_norm / torch.where(ok, ref_norm, torch.ones_like(ref_norm)), unit)


def calibrate_bn(model: nn.Module, entries: list[FoldedConv], images: torch.Tensor,
                 reference: dict[str, torch.Tensor] | None = None) -> None:
    """Rescale each folded convolution (``channel_scales``), set its BN's running statistics to those of the
    rescaled output on ``images`` (N, 3, S, S), and gamma, beta so the eval-mode output is unchanged (see the
    module docstring). ``reference``: state-dict name -> weight whose per-channel norms to restore."""
    sums: dict[nn.BatchNorm2d, list[torch.Tensor]] = {}

    def on_bn(module, inputs):
        x = inputs[0].double()
        dims = (0, 2, 3)
        sums[module] = [x.mean(dims), x.var(dims, unbiased=False)]

    _forward_with_hooks(model, images, [e.bn.register_forward_pre_hook(on_bn) for e in entries])
    with torch.no_grad():
        for entry in entries:
            bn = entry.bn
            mean, var = sums[bn]
            scale = channel_scales(entry, var, reference or {})
            shape = (-1,) + (1,) * (entry.conv.weight.ndim - 1)
            entry.conv.weight.div_(scale.view(shape).to(entry.conv.weight.dtype))
            mean, var, shift = mean / scale, var / scale**2, bn.bias.double().clone()
            bn.running_mean.copy_(mean.to(bn.running_mean.dtype))
            bn.running_var.copy_(var.to(bn.running_var.dtype))
            bn.weight.copy_((scale * torch.sqrt(var + bn.eps)).to(bn.weight.dtype))
            bn.bias.copy_((mean * scale + shift).to(bn.bias.dtype))


def reference_weights(model: nn.Module, pretrained: bool) -> dict[str, torch.Tensor]:
    """Weights whose scale the rebuilt convolutions take: the wheel's pretrained encoder for a Lite0 network
    trained from it (``pretrained``; its state-dict names), none for other networks."""
    from training.encoder import Lite0StarMap, pretrained_state_dict

    if not pretrained or not isinstance(model, Lite0StarMap):
        return {}
    return {"encoder." + k: v for k, v in pretrained_state_dict().items()}


def gamma_ratios(model: nn.Module, reference: dict[str, torch.Tensor]) -> list[float] | None:
    """10th, 50th and 90th percentile over the BNs that have a reference of the median |gamma| / |gamma_ref|
    (how near the rebuilt BN affines are to the reference's scale); None without a reference."""
    state = model.state_dict()
    medians = [float(np.median((state[k].abs() / v.abs().clamp_min(1e-6)).numpy()))
               for k, v in reference.items() if k.endswith(".weight") and v.ndim == 1 and k in state]
    return [float(round(q, 3)) for q in np.percentile(medians, [10, 50, 90])] if medians else None


def parity_with_file(model: nn.Module, path: str, images: torch.Tensor) -> float:
    """Max abs difference between the rebuilt network (eval) and ONNX Runtime on ``images``."""
    import onnxruntime as ort

    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    with torch.no_grad():
        expected = LastStack(model).eval()(images).numpy()
    got = session.run([OUTPUT_NAME], {INPUT_NAME: images.numpy()})[0]
    return float(np.max(np.abs(got - expected)))


def import_model(path: str, images: torch.Tensor) -> tuple[nn.Module, dict[str, Any]]:
    """The network of the exported model ``path`` with its weights (eval mode) and its ``starmap.config``.

    ``images`` (N, 3, S, S) normalised as the model's input, N >= 2: the BN statistics' calibration set, e.g.
    training crops. Raises ValueError when the file is not a StarMap export or parity fails.
    """
    proto = onnx.load(path)
    config = exported_config(proto, path)
    model_config = config_from_dict(config["model_config"])
    model = build_model(model_config, weights_follow=True)  # every weight is loaded below
    reference = reference_weights(model, bool(getattr(model_config, "pretrained", False)))
    size = model_config.input_size
    if images.ndim != 4 or tuple(images.shape[1:]) != (3, size, size) or images.shape[0] < 2:
        raise ValueError(f"calibration images of shape {tuple(images.shape)}: need (N >= 2, 3, {size}, {size})")
    order = conv_order(model, images[:2])
    named = load_named(model, proto)
    with_bn = load_folded(order, _folded_conv_weights(proto, named), named)
    calibrate_bn(model, with_bn, images, reference)
    worst = parity_with_file(model, path, images[: min(len(images), 8)])
    if worst > PARITY_TOLERANCE:
        raise ValueError(f"--model {path}: the rebuilt network differs from the file by {worst:.3g} "
                         f"(> {PARITY_TOLERANCE}); it was not exported from this network")
    config = {**config, "gamma_ratios": gamma_ratios(model, reference)}
    return model.eval(), config


def calibration_images(data: str, split: str, count: int, input_size: int, output_size: int,
                       seed: int = 0) -> torch.Tensor:
    """``count`` crops (count, 3, S, S) of a random subset of ``split`` of the cache ``data``, normalised as in
    training, without augmentation."""
    from training.dataset import StarMapDataset
    from training.targets import TargetConfig
    from training.train import load_split

    records = load_split(data, split)
    dataset = StarMapDataset(records, data, TargetConfig(input_size=input_size, output_size=output_size))
    order = np.random.default_rng(seed).permutation(len(records))[:count]
    if len(order) < 2:
        raise ValueError(f"--data {data}: split {split!r} has {len(records)} samples; the BN calibration needs >= 2")
    return torch.stack([torch.as_tensor(dataset[int(i)]["image"]) for i in sorted(order)])


def write_import(model: nn.Module, config: dict[str, Any], model_path: str, out: str) -> dict[str, Any]:
    """Write the checkpoint ``out``; returns the report printed by ``main``."""
    checkpoint = make_checkpoint(model, None, config.get("progress", {}), config.get("train_config", {}),
                                 config.get("loss_config", {}), config.get("metrics", {}))
    checkpoint["model_config"] = dict(config["model_config"])  # as trained (pretrained flag included)
    save_checkpoint(out, checkpoint)
    train = config.get("train_config", {})
    return {"out": out, "model": model_path, "step": config.get("progress", {}).get("step"),
            "gamma_ratio_p10_p50_p90": config.get("gamma_ratios"), "trained_command": train.get("command")}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m training.onnx_import", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", required=True, help="ONNX model written by training.export (e.g. the shipped one)")
    p.add_argument("--data", required=True, help="synthetic cache whose crops calibrate the BN statistics")
    p.add_argument("--split", default="val", help="split of --data to calibrate on (default val)")
    p.add_argument("--samples", type=int, default=64, help="calibration crops (default 64, at least 2)")
    p.add_argument("--out", required=True, help="checkpoint to write, e.g. runs/lite0_d4/last.pt")
    p.add_argument("--seed", type=int, default=0, help="seed of the calibration subset")
    args = p.parse_args(argv)
    if not os.path.isfile(args.model):
        raise SystemExit(f"--model {args.model}: no such file")
    try:
        config = exported_config(onnx.load(args.model, load_external_data=False), args.model)
        model_config = config_from_dict(config["model_config"])
        images = calibration_images(args.data, args.split, args.samples, model_config.input_size,
                                    model_config.output_size, args.seed)
        model, config = import_model(args.model, images)
    except ValueError as exc:
        raise SystemExit(str(exc)) from exc
    print(json.dumps(write_import(model, config, args.model, args.out)))


if __name__ == "__main__":
    main()
