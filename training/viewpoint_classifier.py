"""The paper's peer baseline: a direct viewpoint classifier on the Lite0 encoder (StarMap, ECCV 2018, Table 2).

Network (``ViewpointClassifier``): the ImageNet EfficientNet-Lite0 of ``training.encoder`` (the ``lite0_128``
preset's encoder, the wheel's state_dict loaded strictly, ImageNet head conv 320 -> 1280 + BN included; only
the 1000-way classifier ``_fc`` is dropped after the load), global average pooling, dropout, and one linear layer
that gives, for each of azimuth a, elevation e and in-plane theta, B bin logits and B per-bin offsets
(classification + offset, as in Mousavian et al. 2017 "3D Bounding Box Estimation" and the paper's "viewpoint
classification" baseline). Input as every network of ``training.model``: (N, 3, S, S) RGB with the ImageNet
normalisation of ``starmap_ros.runtime.model_spec``, converted in the graph to Lite0's (x - 127) / 128. Output: a
dict angle name -> (N, 2, B) tensor, row 0 the bin logits, row 1 the offsets (in bin widths). It has no StarMap
maps: it is a training / evaluation baseline (``training.train_classifier``, ``training.evaluate_classifier``),
not a model the node can run.

Bins (``AngleBins``; angles in radians, Pascal3D+ viewpoint of ``starmap_ros.core.geometry``):

- azimuth and theta are circular: B bins of width w = 2 pi / B whose centres sit at k w (so 0, the most common
  in-plane angle and the azimuth a folded continuous-symmetric view gets, is a bin centre, not an edge);
- elevation is linear over [-pi/2, pi/2]: B bins of width pi / B, centres at -pi/2 + (k + 1/2) w;
- an angle's target is its bin and its offset (angle - centre) / w in [-0.5, 0.5]; decoding takes the argmax
  bin and that bin's offset (clipped to [-0.5, 0.5]): angle = centre + offset w.

Targets come from the dataset item's ``rotation`` (canonical -> view frame of the crop camera, after folding
and augmentation: ``training.dataset``) through ``geometry.viewpoint_from_rotation``; predictions go back
through ``geometry.rotation_from_viewpoint``. Symmetry, as the StarMap targets (``training.symmetry_targets``):
with ``--fold-symmetry`` a continuous-symmetric view's rotation is already folded by the dataset (front to the
camera, azimuth 0); a k-fold view (``fold_order`` k) has k equivalent azimuths a - 2 pi j / k, and its azimuth
loss is the per-object minimum over them (the counterpart of the StarMap CanView minimum, ``training.losses``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from starmap_ros.core.geometry import rotation_from_viewpoint, viewpoint_from_rotation
from starmap_ros.runtime.model_spec import IMAGENET_MEAN, IMAGENET_STD
from training.encoder import (
    HEAD_CHANNELS,
    LITE0_MEAN,
    LITE0_STD,
    NUM_ENCODER_STAGES,
    EfficientNetLite0,
    load_pretrained,
)

ANGLES = ("azimuth", "elevation", "theta")
MAX_FOLD = 4  # candidates j = 0..3 cover k = 1, 2 and 4 (repeats are harmless), as training.losses
TERM_NAMES = (*(f"{a}_{t}" for a in ANGLES for t in ("ce", "offset")), "total")
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class AngleBins:
    """``bins`` bins of one angle (radians): circular (centres k 2 pi / bins, decoded into [wrap_low, wrap_low +
    2 pi)) or linear over [low, high] (edges low + k (high - low) / bins)."""

    bins: int
    circular: bool
    low: float = 0.0
    high: float = TWO_PI
    wrap_low: float = 0.0

    @property
    def width(self) -> float:
        return (TWO_PI if self.circular else self.high - self.low) / self.bins

    def centres(self, index) -> np.ndarray:
        """Bin centres (radians) of bin indices (any shape)."""
        k = np.asarray(index, dtype=np.float64)
        return k * self.width if self.circular else self.low + (k + 0.5) * self.width

    def encode(self, angles) -> tuple[np.ndarray, np.ndarray]:
        """(bin int64, offset float64 in bin widths, [-0.5, 0.5]) of angles (radians, any shape)."""
        a = np.asarray(angles, dtype=np.float64)
        if self.circular:
            index = np.mod(np.rint(a / self.width), self.bins).astype(np.int64)
            # the wrapped difference to the centre, so 359 deg sits in bin 0 at offset -1/15 for 24 bins
            residual = np.mod(a - self.centres(index) + math.pi, TWO_PI) - math.pi
        else:
            index = np.clip(np.floor((a - self.low) / self.width), 0, self.bins - 1).astype(np.int64)
            residual = a - self.centres(index)
        return index, np.clip(residual / self.width, -0.5, 0.5)

    def decode(self, index, offset) -> np.ndarray:
        """Angles (radians) of bins and offsets (bin widths, clipped to [-0.5, 0.5])."""
        a = self.centres(index) + np.clip(np.asarray(offset, dtype=np.float64), -0.5, 0.5) * self.width
        return np.mod(a - self.wrap_low, TWO_PI) + self.wrap_low if self.circular else a


@dataclass(frozen=True)
class ClassifierConfig:
    """The classifier: ``input_size`` S (crop side, px, a multiple of 32), bins per angle, ``pretrained`` Lite0
    weights, ``early_stages`` / ``early_lr_scale`` / ``frozen_stages`` as ``training.encoder.Lite0Config``
    (the same recipe as the ``lite0_128`` preset), ``dropout`` before the linear heads."""

    network: ClassVar[str] = "viewpoint_classifier"

    input_size: int = 128
    azimuth_bins: int = 24
    elevation_bins: int = 12
    theta_bins: int = 24
    pretrained: bool = True
    early_stages: int = 3
    early_lr_scale: float = 0.1
    frozen_stages: int = 0
    dropout: float = 0.2

    def __post_init__(self) -> None:
        counts = (self.input_size, self.azimuth_bins, self.elevation_bins, self.theta_bins)
        if any(not isinstance(v, int) or isinstance(v, bool) or v < 1 for v in counts) or self.input_size % 32:
            raise ValueError(f"ClassifierConfig: input_size a positive multiple of 32, bins positive ints: {self}")
        if not isinstance(self.pretrained, bool) or not 0.0 <= self.dropout < 1.0 or not self.early_lr_scale > 0:
            raise ValueError(f"ClassifierConfig: pretrained a bool, dropout in [0, 1), early_lr_scale > 0: {self}")
        for name in ("early_stages", "frozen_stages"):
            if not 0 <= getattr(self, name) <= NUM_ENCODER_STAGES:
                raise ValueError(f"ClassifierConfig.{name} must be in 0..{NUM_ENCODER_STAGES}")

    @property
    def output_size(self) -> int:
        """The grid of the data set's StarMap targets (S / 4), which the classifier's data loader still builds."""
        return self.input_size // 4

    def angle_bins(self) -> dict[str, AngleBins]:
        """Name -> ``AngleBins``: azimuth in [0, 2 pi), elevation over [-pi/2, pi/2], theta in [-pi, pi)."""
        return {
            "azimuth": AngleBins(self.azimuth_bins, True),
            "elevation": AngleBins(self.elevation_bins, False, -math.pi / 2, math.pi / 2),
            "theta": AngleBins(self.theta_bins, True, wrap_low=-math.pi),
        }

    def to_dict(self) -> dict[str, Any]:
        return {"network": self.network, **asdict(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ClassifierConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known - {"network"}
        if unknown:
            raise ValueError(f"ClassifierConfig: unknown keys {sorted(unknown)}; expected a subset of {sorted(known)}")
        return cls(**{k: v for k, v in d.items() if k != "network"})


class ViewpointClassifier(nn.Module):
    """Lite0 encoder + ImageNet head conv, global pool, dropout, linear bins-and-offsets heads (module docstring)."""

    def __init__(self, config: ClassifierConfig):
        super().__init__()
        self.config = config
        mean, std = torch.tensor(IMAGENET_MEAN), torch.tensor(IMAGENET_STD)
        # ImageNet normalisation -> Lite0's (x - 127) / 128, as training.encoder.Lite0StarMap
        self.register_buffer("input_scale", (255.0 * std / LITE0_STD).view(1, 3, 1, 1), persistent=False)
        self.register_buffer(
            "input_shift", ((255.0 * mean - LITE0_MEAN) / LITE0_STD).view(1, 3, 1, 1), persistent=False
        )
        self.encoder = EfficientNetLite0(config.input_size, head=True)
        if config.pretrained:
            load_pretrained(self.encoder)  # all 296 tensors, strict
        del self.encoder._fc  # the ImageNet classifier: not used, so not trained or saved
        self.bins = {name: b.bins for name, b in config.angle_bins().items()}
        self.dropout = nn.Dropout(config.dropout)
        self.fc = nn.Linear(HEAD_CHANNELS, 2 * sum(self.bins.values()))
        nn.init.normal_(self.fc.weight, std=1e-3)  # near-uniform bins and zero offsets at the start
        nn.init.zeros_(self.fc.bias)
        for s in range(config.frozen_stages):
            for p in (p for m in self.encoder.stage_modules(s) for p in m.parameters()):
                p.requires_grad_(False)

    def train(self, mode: bool = True) -> ViewpointClassifier:
        """As ``nn.Module.train``, but frozen stages stay in eval mode (their BN statistics are not updated)."""
        super().train(mode)
        for s in range(self.config.frozen_stages):
            for m in self.encoder.stage_modules(s):
                m.eval()
        return self

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        e = self.encoder
        y = F.relu6(e._bn1(e._conv_head(e(x * self.input_scale + self.input_shift)[-1])))
        flat = self.fc(self.dropout(y.mean(dim=(2, 3))))
        out, start = {}, 0
        for name, b in self.bins.items():
            out[name] = flat[:, start : start + 2 * b].reshape(-1, 2, b)
            start += 2 * b
        return out


def classifier_param_groups(
    model: ViewpointClassifier, base_lr: float, early_lr_scale: float | None = None
) -> list[dict[str, Any]]:
    """Optimiser groups as ``training.encoder.param_groups`` gives a Lite0 StarMap: the early encoder stages at
    ``base_lr x early_lr_scale`` (None: the config's), the rest at ``base_lr``; each with its ``lr_scale``."""
    scale = model.config.early_lr_scale if early_lr_scale is None else float(early_lr_scale)
    if not scale > 0:
        raise ValueError(f"early-stage learning-rate scale must be > 0, got {scale}")
    early = {
        id(p) for s in range(model.config.early_stages) for m in model.encoder.stage_modules(s) for p in m.parameters()
    }
    trainable = [p for p in model.parameters() if p.requires_grad]
    groups = [
        {"params": [p for p in trainable if id(p) not in early], "lr": base_lr, "lr_scale": 1.0},
        {"params": [p for p in trainable if id(p) in early], "lr": base_lr * scale, "lr_scale": scale},
    ]
    return [g for g in groups if g["params"]]


def rotation_angles(rotations) -> np.ndarray:
    """(N, 3) Pascal3D+ (azimuth, elevation, theta) in radians of (N, 3, 3) canonical -> view rotations."""
    return np.array([viewpoint_from_rotation(r) for r in np.asarray(rotations, dtype=np.float64)]).reshape(-1, 3)


def classifier_targets(rotations, fold_order, config: ClassifierConfig) -> dict[str, np.ndarray]:
    """Bin and offset targets of (N, 3, 3) rotations: ``<angle>_bin`` int64 and ``<angle>_offset`` float64,
    (N, MAX_FOLD) for the azimuth (candidate j: a - 2 pi j / k_n, k_n = ``fold_order`` (N,), 1 = none) and (N,)
    for elevation and theta."""
    angles = rotation_angles(rotations)
    order = np.maximum(np.asarray(fold_order, dtype=np.float64).reshape(-1), 1.0)
    candidates = angles[:, :1] - TWO_PI * np.arange(MAX_FOLD)[None, :] / order[:, None]
    bins = config.angle_bins()
    out = {}
    for i, name in enumerate(ANGLES):
        out[f"{name}_bin"], out[f"{name}_offset"] = bins[name].encode(candidates if i == 0 else angles[:, i])
    return out


def decode_angles(outputs: dict[str, Any], config: ClassifierConfig) -> np.ndarray:
    """(N, 3) angles (radians) of network outputs (name -> (N, 2, B) tensors or arrays): argmax bin + its offset."""
    bins = config.angle_bins()
    columns = []
    for name in ANGLES:
        out = outputs[name]
        out = out.detach().float().cpu().numpy() if torch.is_tensor(out) else np.asarray(out, dtype=np.float64)
        index = np.argmax(out[:, 0], axis=1)
        columns.append(bins[name].decode(index, out[np.arange(len(out)), 1, index]))
    return np.stack(columns, axis=1)


def decode_rotations(outputs: dict[str, Any], config: ClassifierConfig) -> np.ndarray:
    """(N, 3, 3) canonical -> view rotations of network outputs (``decode_angles``, then the Pascal3D+ rule)."""
    return np.array([rotation_from_viewpoint(*a) for a in decode_angles(outputs, config)]).reshape(-1, 3, 3)


@dataclass(frozen=True)
class ClassifierLossConfig:
    """``offset_weight``: multiplier of each angle's offset L1 (bin widths) against its bin cross-entropy."""

    offset_weight: float = 1.0

    def __post_init__(self) -> None:
        if not self.offset_weight >= 0:
            raise ValueError(f"ClassifierLossConfig.offset_weight must be >= 0, got {self.offset_weight}")

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def _angle_terms(out: torch.Tensor, index: torch.Tensor, offset: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-object cross-entropy and offset L1 of one angle: out (N, 2, B); index and offset (N,) or (N, J)
    targets; the terms have the targets' shape."""
    index2, offset2 = index.reshape(len(index), -1), offset.reshape(len(offset), -1)
    ce = -F.log_softmax(out[:, 0], dim=1).gather(1, index2)
    off = (out[:, 1].gather(1, index2) - offset2).abs()
    return ce.reshape(index.shape), off.reshape(index.shape)


def classifier_loss(
    outputs: dict[str, torch.Tensor],
    targets: dict[str, torch.Tensor],
    valid: torch.Tensor,
    config: ClassifierLossConfig = ClassifierLossConfig(),
) -> dict[str, torch.Tensor]:
    """Named terms (``TERM_NAMES``), each the mean over the objects with ``valid`` (N,) viewpoints; ``total``
    (sum of cross-entropies + offset_weight x offset L1s) carries the gradient, the others are detached. The
    azimuth's terms are those of the candidate with the lowest azimuth loss (``classifier_targets``)."""
    w = valid.to(outputs["azimuth"].device).float()
    count = w.sum().clamp(min=1.0)
    terms, total = {}, outputs["azimuth"].new_zeros((), dtype=torch.float32)
    for name in ANGLES:
        out = outputs[name].float()
        ce, off = _angle_terms(out, targets[f"{name}_bin"], targets[f"{name}_offset"].float())
        if ce.dim() == 2:  # azimuth candidates: the per-object minimum
            best = (ce + config.offset_weight * off).argmin(dim=1, keepdim=True)
            ce, off = ce.gather(1, best)[:, 0], off.gather(1, best)[:, 0]
        ce, off = (ce * w).sum() / count, (off * w).sum() / count
        total = total + ce + config.offset_weight * off
        terms[f"{name}_ce"], terms[f"{name}_offset"] = ce.detach(), off.detach()
    terms["total"] = total
    return terms
