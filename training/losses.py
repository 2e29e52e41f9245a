"""Masked L2 loss over all stacks, with named terms and the 3-stage curriculum.

Tensors: every stack's output and the target are (N, 5, G, G) in the channel order of
``starmap_ros.runtime.model_spec.CHANNELS``; the mask is (N, 5, G, G), 1 at the keypoint pixels of channels 1-4 (its
channel 0 is ignored: the starmap counts at every pixel).

Terms, each summed over the stacks (intermediate supervision):

- ``starmap``: mean over all N x G x G pixels of the squared error of channel 0 (the heatmap, peak 1);
- ``canview``: squared error of channels 1-3 at masked pixels, divided by the number of masked elements, i.e.
  the mean squared error of the canonical coordinates (object units, largest side 1) at the keypoints;
- ``depth``: the same for channel 4 (crop-side units);
- ``total``: the weighted sum of the terms that the curriculum stage enables.

Curriculum (``STAGE_TERMS``): stage 1 trains the starmap only, stage 2 adds canview, stage 3 adds depth.
Defaults (``LossConfig``): every weight 1.0. The masked terms are means over keypoint pixels, not over the
whole grid, so they stay on the scale of the starmap term whatever the grid size.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

# Which loss terms enter ``total`` in each curriculum stage, and which output channels each term owns.
STAGE_TERMS: dict[int, tuple[str, ...]] = {
    1: ("starmap",),
    2: ("starmap", "canview"),
    3: ("starmap", "canview", "depth"),
}
TERM_CHANNELS: dict[str, tuple[int, ...]] = {"starmap": (0,), "canview": (1, 2, 3), "depth": (4,)}
TERM_NAMES = ("starmap", "canview", "depth", "total")


@dataclass(frozen=True)
class LossConfig:
    """Per-term weights (dimensionless multipliers of the terms described in the module docstring)."""

    starmap_weight: float = 1.0
    canview_weight: float = 1.0
    depth_weight: float = 1.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (isinstance(value, (int, float)) and value >= 0.0):
                raise ValueError(f"LossConfig.{name} must be a non-negative number, got {value!r}")

    def weight(self, term: str) -> float:
        return float(getattr(self, f"{term}_weight"))

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def check_stage(stage: int) -> int:
    if stage not in STAGE_TERMS:
        raise ValueError(f"curriculum stage must be one of {sorted(STAGE_TERMS)}, got {stage!r}")
    return stage


def _masked_mean(output: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    squared = (output - target) ** 2 * mask
    return squared.sum() / mask.sum().clamp(min=1.0)


def stack_terms(output: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
    """The three terms of one stack's (N, 5, G, G) output; float32 even when the output is half precision."""
    output, target, mask = output.float(), target.float(), mask.float()
    return {
        "starmap": torch.mean((output[:, 0] - target[:, 0]) ** 2),
        "canview": _masked_mean(output[:, 1:4], target[:, 1:4], mask[:, 1:4]),
        "depth": _masked_mean(output[:, 4], target[:, 4], mask[:, 4]),
    }


def starmap_loss(
    outputs: list[torch.Tensor],
    target: torch.Tensor,
    mask: torch.Tensor,
    stage: int,
    config: LossConfig = LossConfig(),
) -> dict[str, torch.Tensor]:
    """Loss terms summed over the stacks' outputs; ``total`` carries the gradient, the others are for logs."""
    check_stage(stage)
    if not outputs:
        raise ValueError("starmap_loss: outputs is an empty list; pass the model's per-stack outputs")
    if target.shape != outputs[-1].shape or mask.shape != target.shape:
        raise ValueError(
            f"starmap_loss: output {tuple(outputs[-1].shape)}, target {tuple(target.shape)} and mask "
            f"{tuple(mask.shape)} must all be (N, 5, G, G) of the same size; check the dataset's output_size"
        )
    sums = {name: outputs[0].new_zeros((), dtype=torch.float32) for name in TERM_CHANNELS}
    for output in outputs:
        for name, value in stack_terms(output, target, mask).items():
            sums[name] = sums[name] + value
    total = sum(config.weight(name) * sums[name] for name in STAGE_TERMS[stage])
    terms = {name: value.detach() for name, value in sums.items()}
    terms["total"] = total
    return terms


def new_channels(previous_stage: int, stage: int) -> tuple[int, ...]:
    """Output channels that become supervised when going from ``previous_stage`` to ``stage``."""
    before = {c for term in STAGE_TERMS[check_stage(previous_stage)] for c in TERM_CHANNELS[term]}
    after = {c for term in STAGE_TERMS[check_stage(stage)] for c in TERM_CHANNELS[term]}
    return tuple(sorted(after - before))


@torch.no_grad()
def zero_output_channels(heads: nn.ModuleList | list[nn.Conv2d], channels: tuple[int, ...]) -> None:
    """Zero the weight rows and biases of ``channels`` in every stack's output convolution (``model.heads``).

    This is the curriculum's "new channels initialised to zero": a channel entering the loss starts from a
    zero prediction instead of whatever the unsupervised rows drifted to.
    """
    for head in heads:
        if not isinstance(head, nn.Conv2d):
            raise TypeError(
                f"zero_output_channels: expected the model's output Conv2d layers, got {type(head)}"
            )
        for c in channels:
            if not 0 <= c < head.out_channels:
                raise ValueError(f"zero_output_channels: channel {c} outside 0..{head.out_channels - 1}")
            head.weight[c].zero_()
            if head.bias is not None:
                head.bias[c].zero_()
