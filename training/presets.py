"""Named model configs (preset name -> config) and a tool that prints their cost.

Each preset is a config of a network family in ``training.model``: the stacked Hourglass
(``training.hourglass.HourglassConfig``, whose docstring gives the units: sizes in pixels, ``input_size`` the
crop side, ``output_size`` the output grid side = ``input_size / 4``, ``depth`` the down-sampling levels) or
StarMap on the ImageNet-pretrained EfficientNet-Lite0 encoder (``training.encoder.Lite0Config``).

Presets (parameters and GFLOP per crop, counted by ``python -m training.presets``, 1 multiply-add = 2 FLOP):

- ``paper``: 2 stacks x 256 features, 2 residual modules per level, depth 4, 256 -> 64 (StarMap, ECCV 2018).
- ``cpu_medium``: 2 stacks x 128 features, 1 module per level, depth 4, 128 -> 32.
- ``cpu_small``: 2 stacks x 64 features, 1 module per level, depth 4, 128 -> 32 (the CPU default). Depth 4
  takes the 32-grid down to 2x2, so the lowest level sees the whole crop, as the paper's 4x4 level does.
- ``tiny``: 1 stack x 16 features, depth 2, 64 -> 16; for tests only.
- ``lite0_128``: pretrained Lite0 encoder, SimpleBaseline decoder (128, 64, 64) with stride-16/8/4 skips,
  128 -> 32; the stem and first two MBConv stages train at 0.1 x the learning rate.
- ``lite0_192``: the same at 192 -> 48 (2.25 x lite0_128's FLOP; fine-tunes from a lite0_128 run with
  ``training.train --init-from``).
- ``lite0_224``: the same at 224 -> 56 (3.06 x lite0_128's FLOP; fine-tunes from a lite0_192 run). A trained one cost
  3.18 x cpu_small per crop on the 2-core machine, inside issue 15's 4 x limit (docs/ablation.md, "A 224 px link").
- ``lite0_256``: the same at 256 -> 64.
"""

from __future__ import annotations

import argparse
import time

import torch

from training.model import HourglassConfig, Lite0Config, ModelConfig, build_model, count_flops, count_parameters

PRESETS: dict[str, ModelConfig] = {
    "paper": HourglassConfig(num_stacks=2, features=256, modules_per_level=2, depth=4, input_size=256,
                             output_size=64),
    "cpu_medium": HourglassConfig(num_stacks=2, features=128, modules_per_level=1, depth=4, input_size=128,
                                  output_size=32),
    "cpu_small": HourglassConfig(num_stacks=2, features=64, modules_per_level=1, depth=4, input_size=128,
                                 output_size=32),
    "tiny": HourglassConfig(num_stacks=1, features=16, modules_per_level=1, depth=2, input_size=64, output_size=16),
    "lite0_128": Lite0Config(input_size=128, output_size=32),
    "lite0_192": Lite0Config(input_size=192, output_size=48),
    "lite0_224": Lite0Config(input_size=224, output_size=56),
    "lite0_256": Lite0Config(input_size=256, output_size=64),
}


def get_preset(name: str) -> ModelConfig:
    """The named preset; an unknown name raises ValueError listing the known ones."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown model preset {name!r}; choose one of {sorted(PRESETS)}") from None


def benchmark(config: ModelConfig, batch_size: int, steps: int) -> float:
    """Training images per second (forward, backward, RMSprop step) on random crops, after one warm-up step."""
    model = build_model(config).train()
    optimizer = torch.optim.RMSprop(model.parameters(), lr=2.5e-4)
    x = torch.randn(batch_size, 3, config.input_size, config.input_size)
    target = torch.zeros(batch_size, config.out_channels, config.output_size, config.output_size)
    start = 0.0
    for step in range(steps + 1):
        if step == 1:
            start = time.perf_counter()
        loss = sum(((out - target) ** 2).mean() for out in model(x))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return batch_size * steps / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m training.presets",
        description="Print each preset's parameter count and GFLOP per crop (and optionally its training speed).",
    )
    parser.add_argument("--preset", action="append", help="preset to describe (repeatable; default: all)")
    parser.add_argument(
        "--benchmark-steps",
        type=int,
        default=0,
        help="also time this many training steps on random data (0: no timing)",
    )
    parser.add_argument("--batch-size", type=int, default=16, help="batch size of the timing")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    for name in args.preset or sorted(PRESETS):
        config = get_preset(name)
        model = build_model(config)
        line = f"{name:11s} params {count_parameters(model) / 1e6:7.3f} M   GFLOP/crop {count_flops(model) / 1e9:7.3f}"
        if args.benchmark_steps > 0:
            line += f"   train {benchmark(config, args.batch_size, args.benchmark_steps):6.1f} img/s"
        print(f"{line}   {config}", flush=True)


if __name__ == "__main__":
    main()
