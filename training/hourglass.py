"""The stacked Hourglass network (Newell et al. 2016) as StarMap uses it: 5 output channels, no activation.

Shapes: input (N, 3, S, S) normalised RGB (``starmap_ros.runtime.model_spec.ModelSpec.normalize``), S =
``config.input_size``; every stack outputs (N, 5, G, G), G = S / 4, channels in the order of
``starmap_ros.runtime.model_spec.CHANNELS`` (starmap, canview x, y, z, depth). ``StackedHourglass.forward``
returns the list of per-stack outputs (intermediate supervision); ``LastStack`` wraps it to return only the
last one, which is what is exported and what the node runs.
"""

from __future__ import annotations

import torch
from torch import nn

from training.presets import ModelConfig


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

    def __init__(self, config: ModelConfig):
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


class LastStack(nn.Module):
    """Wraps a ``StackedHourglass`` to return only the last stack's (N, 5, G, G) output (for export)."""

    def __init__(self, model: StackedHourglass):
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)[-1]


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def count_flops(model: StackedHourglass) -> int:
    """FLOP of one crop's forward pass, counting convolutions only (2 FLOP per multiply-add).

    Batch norm, ReLU, pooling and additions are a fraction of a percent of the total and left out.
    """
    total = 0

    def hook(module: nn.Conv2d, _inputs, output: torch.Tensor) -> None:
        nonlocal total
        kh, kw = module.kernel_size
        macs_per_output = (module.in_channels // module.groups) * kh * kw
        total += 2 * output.numel() * macs_per_output

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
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
