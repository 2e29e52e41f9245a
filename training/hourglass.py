"""The stacked Hourglass network (Newell et al. 2016) as StarMap uses it, and its config ``HourglassConfig``.

Shapes: input (N, 3, S, S) normalised RGB (``starmap_ros.runtime.model_spec.ModelSpec.normalize``), S =
``config.input_size``; every stack outputs (N, 5, G, G), G = ``config.output_size`` = S / 4, channels in the
order of ``starmap_ros.runtime.model_spec.CHANNELS`` (starmap, canview x, y, z, depth), no activation.
``StackedHourglass.forward`` returns the list of per-stack outputs (intermediate supervision);
``training.model.LastStack`` wraps any network to return only the last one (what is exported and run).

Sizes are in pixels: ``input_size`` is the side of the square RGB crop fed to the network, ``output_size``
the side of the output grid (always ``input_size / 4``: the stem halves twice). ``depth`` is the number of
recursive down-sampling levels inside each hourglass; the lowest level works at ``output_size / 2**depth``.
Named configs live in ``training.presets``; ``training.model`` builds a network from any config.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar

import torch
from torch import nn


@dataclass(frozen=True)
class HourglassConfig:
    """Architecture of a stacked Hourglass; see the module docstring for units.

    ``to_dict`` leaves the network name out (``training.model`` reads a dict without one as an Hourglass),
    so the ``model_config`` of every checkpoint and exported model stays what it has always been.
    """

    network: ClassVar[str] = "hourglass"

    num_stacks: int = 2
    features: int = 256
    modules_per_level: int = 2
    depth: int = 4
    input_size: int = 256
    output_size: int = 64
    out_channels: int = 5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"HourglassConfig.{f.name} must be a positive integer, got {value!r}")
        if self.input_size != 4 * self.output_size:
            raise ValueError(
                f"HourglassConfig: input_size ({self.input_size}) must be 4 x output_size ({self.output_size}); "
                "the stem down-samples by 4"
            )
        if self.output_size % (2**self.depth) != 0:
            raise ValueError(
                f"HourglassConfig: output_size {self.output_size} is not divisible by 2**depth={2**self.depth}; "
                "lower depth or pick an output size that halves cleanly"
            )
        if self.features % 2 != 0:
            raise ValueError(f"HourglassConfig.features must be even (bottlenecks halve it), got {self.features}")

    def to_dict(self) -> dict[str, int]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HourglassConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(
                f"HourglassConfig: unknown keys {sorted(unknown)}; expected a subset of {sorted(known)}"
            )
        return cls(**{k: int(v) for k, v in d.items()})


class Residual(nn.Module):
    """Pre-activation bottleneck: BN-ReLU-conv1x1 (c/2), BN-ReLU-conv3x3 (c/2), BN-ReLU-conv1x1 (c) + skip."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        mid = out_channels // 2
        self.body = nn.Sequential(
            nn.BatchNorm2d(in_channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(in_channels, mid, 1),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, mid, 3, padding=1),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, out_channels, 1),
        )
        # A 1x1 projection only where the channel count changes; identity otherwise.
        self.skip = nn.Identity() if in_channels == out_channels else nn.Conv2d(in_channels, out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x) + self.skip(x)


def residual_chain(channels: int, count: int) -> nn.Sequential:
    return nn.Sequential(*[Residual(channels, channels) for _ in range(count)])


class Hourglass(nn.Module):
    """One hourglass of ``depth`` recursive levels; keeps the spatial size and the channel count."""

    def __init__(self, depth: int, features: int, modules_per_level: int):
        super().__init__()
        self.up = residual_chain(features, modules_per_level)
        self.down = residual_chain(features, modules_per_level)
        if depth > 1:
            self.inner: nn.Module = Hourglass(depth - 1, features, modules_per_level)
        else:
            self.inner = residual_chain(features, modules_per_level)
        self.after = residual_chain(features, modules_per_level)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skip = self.up(x)
        low = self.down(nn.functional.max_pool2d(x, 2))
        low = self.after(self.inner(low))
        return skip + nn.functional.interpolate(low, scale_factor=2.0, mode="nearest")


def conv_bn_relu(in_channels: int, out_channels: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 1), nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True)
    )


class StackedHourglass(nn.Module):
    """Stem (conv7 stride 2, residuals, max-pool: S -> S/4) then ``num_stacks`` hourglasses with heads.

    ``heads[i]`` is the stack's final 1x1 convolution to the 5 output channels; between stacks the features
    and the output are remapped by 1x1 convolutions and added back (``remap_features``, ``remap_outputs``).
    """

    def __init__(self, config: HourglassConfig):
        super().__init__()
        self.config = config
        f, m = config.features, config.modules_per_level
        stem_mid = max(f // 2, 16)
        self.stem = nn.Sequential(
            nn.Conv2d(3, stem_mid // 2, 7, stride=2, padding=3),
            nn.BatchNorm2d(stem_mid // 2),
            nn.ReLU(inplace=True),
            Residual(stem_mid // 2, stem_mid),
            nn.MaxPool2d(2),
            Residual(stem_mid, stem_mid),
            Residual(stem_mid, f),
        )
        n = config.num_stacks
        self.hourglasses = nn.ModuleList([Hourglass(config.depth, f, m) for _ in range(n)])
        self.features = nn.ModuleList(
            [nn.Sequential(residual_chain(f, m), conv_bn_relu(f, f)) for _ in range(n)]
        )
        self.heads = nn.ModuleList([nn.Conv2d(f, config.out_channels, 1) for _ in range(n)])
        self.remap_features = nn.ModuleList([nn.Conv2d(f, f, 1) for _ in range(n - 1)])
        self.remap_outputs = nn.ModuleList([nn.Conv2d(config.out_channels, f, 1) for _ in range(n - 1)])

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(x)
        outputs = []
        for i in range(self.config.num_stacks):
            features = self.features[i](self.hourglasses[i](x))
            out = self.heads[i](features)
            outputs.append(out)
            if i < self.config.num_stacks - 1:
                x = x + self.remap_features[i](features) + self.remap_outputs[i](out)
        return outputs
