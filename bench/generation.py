"""Synthetic generation images/s, and a training step's images/s with the data loader's share of it.

- generation: ``render_sample`` + ``write_image`` of the synthetic generator (``training.synthetic``), one
  sample at a time in this process (one worker; the generator's ``--workers N`` runs N such processes);
- training step: ``training.engine.train_step`` (forward, masked L2 loss at curriculum stage 3, backward,
  RMSprop) of a preset on batches of ``StarMapDataset`` (read, crop, augment, targets) from a small cache of
  that generator, ``DataLoader(num_workers=0)`` so the loader's own cost shows: loader share = time in
  ``next(batch)`` / (that + the step). ``python -m training.train --workers N`` overlaps the loader with the
  step in N processes, which on a machine with as many cores as threads mostly moves that share around;
- new step vs current step (``measure_step_comparison``, issue 13): the same measurement with the new step's
  settings (model and batches channels_last, images from the pre-decoded uint8 memmap cache
  ``training.cache_memmap``, bfloat16 autocast only where the CPU reports AMX / AVX512-BF16) beside the current
  one, in alternating rounds so both see the same machine load; ``speedup`` = new / current images/s.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bench.timing import inverted, summarize


def measure_generation(folder: Path, samples: int, size: int = 256, seed: int = 0) -> dict:
    """Images/s of rendering and writing ``samples`` synthetic samples (after one untimed warm-up).

    ``folder`` becomes a small cache (images and ``train.jsonl``) that ``measure_training_step`` reads.
    """
    from training.records import write_records
    from training.synthetic.generate import GenerateConfig, render_sample, write_image

    config = GenerateConfig(size=size, seed=seed)
    folder = Path(folder)
    (folder / "images" / "train").mkdir(parents=True, exist_ok=True)
    times, records = [], []
    for index in range(samples + 1):
        start = time.perf_counter()
        image, record = render_sample(config, "train", index)
        write_image(folder / record.image_path, image)
        if index:
            times.append((time.perf_counter() - start) * 1e3)
        records.append(record)
    write_records(str(folder / "train.jsonl"), records)
    per_image = summarize(times)
    return {
        "size": size,
        "samples": samples,
        "ms_per_image": per_image,
        "images_per_s": inverted(per_image, 1e3),
    }


def _loader(cache: Path, config, batch_size: int, seed: int, image_cache=None):
    import torch
    from torch.utils.data import DataLoader

    from training.augment import AugmentConfig
    from training.dataset import StarMapDataset
    from training.records import read_records
    from training.targets import TargetConfig

    records = read_records(str(cache / "train.jsonl"))
    dataset = StarMapDataset(
        records, cache, TargetConfig(config.input_size, config.output_size), AugmentConfig(), seed,
        image_cache=image_cache,
    )
    generator = torch.Generator().manual_seed(seed)
    return DataLoader(
        dataset, batch_size=batch_size, shuffle=True, drop_last=True, num_workers=0, generator=generator
    )


def measure_training_step(
    cache: Path, preset: str, batch_size: int, steps: int, threads: int, seed: int = 0, new_step: bool = False
) -> dict:
    """Images/s of ``steps`` training steps of ``preset`` (after one warm-up) and the loader's share, on the
    cache ``measure_generation`` wrote (at least ``batch_size`` samples); ``new_step``: the new step's settings
    (module docstring)."""
    import torch

    from training.cache_memmap import ensure_memmap
    from training.engine import Precision, Progress, train_step
    from training.hourglass import StackedHourglass
    from training.losses import LossConfig
    from training.presets import get_preset

    torch.set_num_threads(int(threads))
    cache = Path(cache)
    config = get_preset(preset)
    torch.manual_seed(seed)
    model = StackedHourglass(config).train()
    if new_step:
        model = model.to(memory_format=torch.channels_last)
    optimizer = torch.optim.RMSprop(model.parameters(), lr=2.5e-4)
    precision = Precision(torch.device("cpu"), cpu_bf16="auto" if new_step else "off", channels_last=new_step)
    image_cache = ensure_memmap(cache, "train") if new_step else None
    progress, losses = Progress(stage=3), LossConfig()
    loader_ms, step_ms, batches = [], [], iter(())
    for step in range(steps + 1):
        start = time.perf_counter()
        batch = next(batches, None)
        if batch is None:
            batches = iter(_loader(cache, config, batch_size, seed + step, image_cache))
            batch = next(batches)
        loaded = time.perf_counter()
        train_step(model, batch, optimizer, 3, losses, precision, progress)
        done = time.perf_counter()
        if step:
            loader_ms.append((loaded - start) * 1e3)
            step_ms.append((done - loaded) * 1e3)
    total = np.add(loader_ms, step_ms)
    per_image = summarize(total / batch_size)
    return {
        "preset": preset,
        "batch_size": batch_size,
        "steps": steps,
        "threads": int(threads),
        "images_per_s": inverted(per_image, 1e3),
        "loader_ms": summarize(loader_ms),
        "step_ms": summarize(step_ms),
        "loader_share": float(np.median(np.array(loader_ms) / total)),
        "step": "new" if new_step else "current",
        "precision": precision.path,
        "per_batch_images_per_s": (batch_size * 1e3 / total).tolist(),
    }


def measure_step_comparison(cache: Path, preset: str, batch_size: int, steps: int, threads: int,
                            rounds: int = 2, seed: int = 0) -> dict:
    """The current and the new training step side by side: ``rounds`` alternating runs of ``steps`` steps each
    (current first), pooled per variant; ``speedup`` = median images/s new / current."""
    pooled: dict[str, list[float]] = {"current": [], "new": []}
    last: dict[str, dict] = {}
    for _ in range(rounds):
        for name in ("current", "new"):
            result = measure_training_step(cache, preset, batch_size, steps, threads, seed, new_step=name == "new")
            pooled[name] += result.pop("per_batch_images_per_s")
            last[name] = result
    for name, rates in pooled.items():
        last[name]["images_per_s"] = summarize(rates)
    speedup = float(np.median(pooled["new"]) / np.median(pooled["current"]))
    return {"current": last["current"], "new": last["new"], "speedup": speedup, "rounds": rounds}
