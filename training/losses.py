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

Symmetry (``fold_order``, (N,) ints, optional): for an object with a discrete k-fold symmetry about its canonical
up axis (k = 2 or 4; 1 = none) the canview error is the per-object minimum over the k equivalent targets, the
target's canonical xy turned by 2 pi j / k about z (the NOCS recipe; never a per-pixel minimum), so any of the k
equivalent answers costs the same. The normalisation (masked elements of the batch) is unchanged, so with every
order 1 the term is exactly today's.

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


MAX_FOLD = 4  # the largest discrete order; candidates j = 0..3 cover k = 1, 2 and 4 (repeats are harmless)


def symmetric_canview_error(output: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                            fold_order: torch.Tensor) -> torch.Tensor:
    """Canview term (scalar) with the per-object minimum over each object's k equivalent targets.

    output, target, mask (N, 3, G, G) canview channels; fold_order (N,) ints in {1, 2, 4}. Candidate j turns the
    target's (x, y) by 2 pi j / k_n about z (x' = c x - s y, y' = s x + c y); z is unchanged.
    """
    order = fold_order.to(output.device).float().clamp(min=1.0).view(-1, 1)  # (N, 1)
    angles = 2.0 * torch.pi * torch.arange(MAX_FOLD, device=output.device).float().view(1, -1) / order
    c, s = torch.cos(angles)[:, :, None, None], torch.sin(angles)[:, :, None, None]  # (N, J, 1, 1)
    x, y, z = target[:, 0:1], target[:, 1:2], target[:, 2:3]  # (N, 1, G, G)
    error_z = ((output[:, 2:3] - z) ** 2 * mask[:, 2:3]).sum(dim=(1, 2, 3))  # (N,) the same for every j
    error_xy = (((output[:, 0:1] - (c * x - s * y)) ** 2 * mask[:, 0:1]
                 + (output[:, 1:2] - (s * x + c * y)) ** 2 * mask[:, 1:2]).sum(dim=(2, 3)))  # (N, J)
    per_object = error_xy.min(dim=1).values + error_z
    return per_object.sum() / mask.sum().clamp(min=1.0)


def stack_terms(output: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                fold_order: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The three terms of one stack's (N, 5, G, G) output; float32 even when the output is half precision.
    ``fold_order`` (N,): each object's discrete symmetry order for the canview minimum (None: all 1)."""
    output, target, mask = output.float(), target.float(), mask.float()
    if fold_order is None or not bool((fold_order > 1).any()):
        canview = _masked_mean(output[:, 1:4], target[:, 1:4], mask[:, 1:4])
    else:
        canview = symmetric_canview_error(output[:, 1:4], target[:, 1:4], mask[:, 1:4], fold_order)
    return {
        "starmap": torch.mean((output[:, 0] - target[:, 0]) ** 2),
        "canview": canview,
        "depth": _masked_mean(output[:, 4], target[:, 4], mask[:, 4]),
    }


def starmap_loss(
    outputs: list[torch.Tensor],
    target: torch.Tensor,
    mask: torch.Tensor,
    stage: int,
    config: LossConfig = LossConfig(),
    fold_order: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Loss terms summed over the stacks' outputs; ``total`` carries the gradient, the others are for logs.
    ``fold_order`` (N,) optional: each object's discrete symmetry order (module docstring)."""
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
        for name, value in stack_terms(output, target, mask, fold_order).items():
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
