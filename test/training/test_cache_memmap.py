"""The pre-decoded uint8 memmap image cache: round trip, lazy per-process map, the dataset reads from it."""

from __future__ import annotations

import pickle

import cv2
import numpy as np
import pytest
import torch

from test.training.test_symmetry_targets import SMALL, _record
from training.cache_memmap import MemmapImages, build_memmap, ensure_memmap, main
from training.dataset import StarMapDataset, load_rgb
from training.records import write_records


@pytest.fixture()
def cache(tmp_path):
    rng = np.random.default_rng(0)
    records = []
    for i, (h, w) in enumerate([(64, 64), (48, 80), (64, 64)]):
        cv2.imwrite(str(tmp_path / f"{i}.png"), rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8))
        records.append(_record(np.eye(3), rng.uniform(-0.3, 0.3, (4, 3)), f"{i}.png", "none"))
    records.append(records[0])  # the same image twice is cached once
    write_records(str(tmp_path / "train.jsonl"), records)
    return tmp_path, records


def test_round_trip_and_lazy_map(cache):
    root, records = cache
    build_memmap(root, "train")
    images = MemmapImages(root, "train")
    assert len(images) == 3 and images.get("missing.png") is None
    for i in range(3):
        assert np.array_equal(images.get(f"{i}.png"), load_rgb(root / f"{i}.png"))
    clone = pickle.loads(pickle.dumps(images))
    assert clone._map is None and np.array_equal(clone.get("1.png"), images.get("1.png"))


def test_dataset_items_are_the_same_with_the_cache(cache):
    root, records = cache
    plain = StarMapDataset(records, root, SMALL)
    cached = StarMapDataset(records, root, SMALL, image_cache=ensure_memmap(root, "train"))
    for i in range(len(records)):
        assert torch.equal(plain[i]["image"], cached[i]["image"])


def test_cli_and_missing_cache(cache, capsys):
    root, _ = cache
    with pytest.raises(FileNotFoundError, match="training.cache_memmap"):
        MemmapImages(root, "train")
    assert main(["--data", str(root), "--splits", "train"]) == 0 and "3 images" in capsys.readouterr().out
    assert main(["--data", str(root), "--splits", "val"]) == 2
