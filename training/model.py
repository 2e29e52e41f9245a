"""Which network a model config builds, what every network promises, and the ``ModelSpec`` it is exported with.

The contract every network family keeps (the stacked Hourglass, ``training.hourglass``, and StarMap on a
pretrained EfficientNet-Lite0 encoder, ``training.encoder``):

- built from a frozen config dataclass with ``input_size`` S and ``output_size`` G (pixels), ``to_dict`` /
  ``from_dict``, and a class attribute ``network`` naming the family;
- ``forward(x)`` takes (N, 3, S, S) normalised RGB and returns a list of (N, 5, G, G) outputs, one per
  supervised stage, the last being what is exported (``LastStack``); channels as
  ``starmap_ros.runtime.model_spec.CHANNELS``;
- ``.config`` holds its config and ``.heads`` the final 1x1 convolutions to the 5 channels (the curriculum
  zeroes their rows, ``training.losses.zero_output_channels``).

Every family other than the Hourglass registers its config and module classes in ``NETWORKS``; its
``to_dict`` carries ``"network": <name>`` so that ``config_from_dict`` finds it again. A dict without that key
is an Hourglass config (every checkpoint and model written before the second family).

One registered family breaks the output contract on purpose: ``viewpoint_classifier``
(``training.viewpoint_classifier``), the paper's direct-viewpoint baseline, returns angle bins and offsets, not
StarMap maps. It is registered so that checkpoints carry and rebuild it (``training.checkpoint``); it is trained
by ``training.train_classifier``, scored by ``training.evaluate_classifier``, and never exported for the node.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from starmap_ros.runtime.model_spec import ModelSpec
from training.encoder import Lite0Config, Lite0StarMap
from training.hourglass import HourglassConfig, StackedHourglass
from training.viewpoint_classifier import ClassifierConfig, ViewpointClassifier

#: The config type of any network family.
ModelConfig = HourglassConfig | Lite0Config | ClassifierConfig
#: Network family name -> (config class, module class).
NETWORKS: dict[str, tuple[type, type[nn.Module]]] = {
    "hourglass": (HourglassConfig, StackedHourglass),
    "lite0": (Lite0Config, Lite0StarMap),
    "viewpoint_classifier": (ClassifierConfig, ViewpointClassifier),
}
DEFAULT_NETWORK = "hourglass"


def _family(name: str) -> tuple[type, type[nn.Module]]:
    try:
        return NETWORKS[name]
    except KeyError:
        raise ValueError(f"unknown network {name!r}; known networks: {sorted(NETWORKS)}") from None


def build_model(config: ModelConfig, *, weights_follow: bool = False) -> nn.Module:
    """A freshly initialised network of ``config``'s family (weights drawn from torch's global generator).

    ``weights_follow``: the caller loads every weight next (a checkpoint, ``--init-from``, ``--resume``), so a
    ``pretrained`` encoder is not read from its package, which then need not be installed (a GPU machine that
    cannot install it, ``training/gpu_link.sh``); the module's ``.config`` still says ``pretrained`` (where its
    weights descend from) and the random draws are the same.
    """
    config_class, module_class = _family(getattr(config, "network", ""))
    if not isinstance(config, config_class):
        raise TypeError(f"build_model: expected a {config_class.__name__}, got {type(config).__name__}")
    if weights_follow and getattr(config, "pretrained", False):
        module = module_class(dataclasses.replace(config, pretrained=False))
        module.config = config
        return module
    return module_class(config)


def config_from_dict(d: Mapping[str, Any]) -> ModelConfig:
    """The config a ``to_dict`` produced (a checkpoint's ``model_config``); bad keys raise ValueError."""
    fields = dict(d)
    config_class, _ = _family(str(fields.pop("network", DEFAULT_NETWORK)))
    return config_class.from_dict(fields)


def is_network(module: nn.Module) -> bool:
    """Whether ``module`` is the bare network of a registered family (not a wrapper around one)."""
    return isinstance(module, tuple(module_class for _, module_class in NETWORKS.values()))


class FrozenStatsBatchNorm2d(nn.BatchNorm2d):
    """A BatchNorm2d that normalises with its running statistics in train mode too (they never update); its
    affine parameters still train. Same parameters and state dict as nn.BatchNorm2d (``freeze_bn_statistics``)."""

    def train(self, mode: bool = True) -> FrozenStatsBatchNorm2d:
        return super().train(False)


def freeze_bn_statistics(model: nn.Module) -> int:
    """Turn every nn.BatchNorm2d of ``model`` into a FrozenStatsBatchNorm2d in place; returns how many."""
    count = 0
    for module in model.modules():
        if type(module) is nn.BatchNorm2d:
            module.__class__ = FrozenStatsBatchNorm2d
            module.eval()
            count += 1
    return count


class LastStack(nn.Module):
    """Wraps a network to return only its last (N, 5, G, G) output (for export)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)[-1]


def spec_for(
    config: ModelConfig, facts: Mapping[str, Any] | None = None, templates: Mapping[str, Any] | None = None
) -> ModelSpec:
    """The ``ModelSpec`` of a network of ``config``: its sizes, ``facts`` (training config JSON: model, loss,
    CLI settings, progress, metrics) and ``templates`` (the templates JSON object; None: no categories)."""
    return ModelSpec.for_model(config.input_size, config.output_size, config=facts, templates=templates)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def count_flops(model: nn.Module) -> int:
    """FLOP of one crop's forward pass, counting convolutions and transposed convolutions only (2 FLOP per
    multiply-add; a transposed convolution's multiply-adds are its input elements x out_channels / groups x
    kernel area).

    Batch norm, ReLU, pooling and additions are a fraction of a percent of the total and left out.
    """
    total = 0

    def hook(module: nn.Conv2d | nn.ConvTranspose2d, inputs, output: torch.Tensor) -> None:
        nonlocal total
        kh, kw = module.kernel_size
        if isinstance(module, nn.ConvTranspose2d):
            total += 2 * inputs[0].numel() * (module.out_channels // module.groups) * kh * kw
        else:
            total += 2 * output.numel() * (module.in_channels // module.groups) * kh * kw

    convs = (nn.Conv2d, nn.ConvTranspose2d)
    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, convs)]
    was_training = model.training
    try:
        model.eval()
        size = model.config.input_size
        with torch.no_grad():
            model(torch.zeros(1, 3, size, size))
    finally:
        for h in handles:
            h.remove()
        model.train(was_training)
    return total

