"""A pre-decoded uint8 image cache, so data-loader workers do not decode PNGs every step (issue 13).

    python -m training.cache_memmap --data data/synthetic/default --splits train val

Writes, per split, ``<data>/memmap/<split>.u8`` (every image of ``<split>.jsonl`` as RGB uint8 rows, concatenated
in record order, each image once) and ``<split>.index.json`` ({"images": {image_path: [offset, h, w]}, "bytes"}).
``MemmapImages`` opens it lazily in each process (a forked or spawned worker maps the file itself instead of
receiving a copy) and returns read-only (H, W, 3) views; ``StarMapDataset(image_cache=...)`` uses them in place of
``load_rgb``. A cache older than its split file is rebuilt by ``ensure_memmap``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from training.records import read_records

FOLDER = "memmap"


def cache_paths(data, split: str) -> tuple[Path, Path]:
    """(data file, index file) of ``split``'s cache under ``data``."""
    folder = Path(data) / FOLDER
    return folder / f"{split}.u8", folder / f"{split}.index.json"


def build_memmap(data, split: str) -> Path:
    """Decode every image of ``<data>/<split>.jsonl`` once into the split's cache; returns the data file."""
    from training.dataset import load_rgb

    data = Path(data)
    records = read_records(str(data / f"{split}.jsonl"))
    raw_path, index_path = cache_paths(data, split)
    raw_path.parent.mkdir(parents=True, exist_ok=True)
    images: dict[str, list[int]] = {}
    offset = 0
    with open(raw_path, "wb") as f:
        for record in records:
            if record.image_path in images:
                continue
            path = Path(record.image_path)
            image = np.ascontiguousarray(load_rgb(path if path.is_absolute() else data / path))
            f.write(image.tobytes())
            images[record.image_path] = [offset, int(image.shape[0]), int(image.shape[1])]
            offset += image.nbytes
    index_path.write_text(json.dumps({"images": images, "bytes": offset}), encoding="utf-8")
    return raw_path


def ensure_memmap(data, split: str) -> MemmapImages:
    """The split's cache, built first when missing or older than ``<split>.jsonl``."""
    raw_path, index_path = cache_paths(data, split)
    split_file = Path(data) / f"{split}.jsonl"
    if not index_path.exists() or index_path.stat().st_mtime < split_file.stat().st_mtime:
        build_memmap(data, split)
    return MemmapImages(data, split)


class MemmapImages:
    """Read-only (H, W, 3) uint8 RGB views of one split's cached images, by record ``image_path``."""

    def __init__(self, data, split: str) -> None:
        self.raw_path, index_path = cache_paths(data, split)
        if not index_path.exists() or not self.raw_path.exists():
            raise FileNotFoundError(f"no memmap cache for split {split!r} under {data}: run "
                                    f"python -m training.cache_memmap --data {data} --splits {split}")
        index = json.loads(index_path.read_text(encoding="utf-8"))
        self.images = {path: tuple(v) for path, v in index["images"].items()}
        self.size = int(index["bytes"])
        self._map: np.memmap | None = None

    def __len__(self) -> int:
        return len(self.images)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_map"] = None  # each worker maps the file itself
        return state

    def get(self, image_path: str) -> np.ndarray | None:
        """The image of ``image_path`` (a read-only view), or None when it is not in the cache."""
        entry = self.images.get(image_path)
        if entry is None:
            return None
        if self._map is None:
            self._map = np.memmap(self.raw_path, dtype=np.uint8, mode="r", shape=(max(self.size, 1),))
        offset, h, w = entry
        return self._map[offset:offset + h * w * 3].reshape(h, w, 3)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.cache_memmap", description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, help="data cache directory with <split>.jsonl and images")
    parser.add_argument("--splits", nargs="+", default=["train", "val"], help="splits to cache (default train val)")
    args = parser.parse_args(argv)
    for split in args.splits:
        if not (Path(args.data) / f"{split}.jsonl").exists():
            print(f"error: {args.data} has no {split}.jsonl", file=sys.stderr)
            return 2
        path = build_memmap(args.data, split)
        print(f"{split}: {len(MemmapImages(args.data, split))} images, {path.stat().st_size / 1e6:.1f} MB in {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
