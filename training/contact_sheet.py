"""A PNG contact sheet of cached samples: keypoints with ids, the object box and the ground-truth axes.

    python -m training.contact_sheet --cache data/synthetic/default --out docs/samples.png --n 24

Each tile shows one record (title: category, visible / total keypoints, "trunc" / "occl" flags): visible
keypoints filled, hidden ones hollow, each labelled with its id (the index of its name in the category
template, from the cache's templates.json when present), the object box, and the canonical x / y / z axes
(red / green / blue) drawn with the ground-truth rotation from the object's centre: in perspective when the
record carries its view-frame translation (synthetic records), otherwise orthographically at the box
centre. Samples are taken round-robin over categories, in file order.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from starmap_ros.core.keypoint_ids import load_templates
from training.records import SPLITS, SampleRecord, read_records

AXIS_COLORS_BGR = ((0, 0, 255), (0, 200, 0), (255, 80, 0))  # x red, y green, z blue
AXIS_LENGTH = 0.35  # canonical units (the object's largest side is 1)


def keypoint_color(index: int) -> tuple[int, int, int]:
    """A distinct BGR colour per keypoint id (golden-ratio hues)."""
    hue = int((index * 0.618034 % 1.0) * 179)
    return tuple(int(c) for c in cv2.cvtColor(np.uint8([[[hue, 220, 255]]]), cv2.COLOR_HSV2BGR)[0, 0])


def axis_endpoints(record: SampleRecord) -> tuple[np.ndarray, np.ndarray]:
    """Image points of the object's origin (2,) and of its three axis tips (3, 2), in pixels."""
    rotation = record.rotation()
    translation = record.extra.get("translation")
    if translation is not None:
        k = np.asarray(record.intrinsics, dtype=np.float64)
        points = np.vstack([np.zeros(3), AXIS_LENGTH * np.eye(3)]) @ rotation.T + np.asarray(translation)
        optical = points * np.array([1.0, -1.0, -1.0])  # view -> optical frame
        pixels = optical @ k.T
        pixels = pixels[:, :2] / pixels[:, 2:3]
        return pixels[0], pixels[1:]
    x0, y0, x1, y1 = record.box
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    scale = max(x1 - x0, y1 - y0) * AXIS_LENGTH
    tips = centre + scale * np.stack([rotation[0], -rotation[1]], axis=1)  # view y up -> image rows down
    return centre, tips


def draw_record(image: np.ndarray, record: SampleRecord, names: tuple[str, ...] | None = None,
                scale: float = 1.0, show_names: bool = False) -> np.ndarray:
    """Draw keypoints, ids, box and axes of ``record`` on a BGR copy of ``image`` resized by ``scale``."""
    out = cv2.resize(image, None, fx=scale, fy=scale) if scale != 1 else image.copy()
    x0, y0, x1, y1 = (np.asarray(record.box) * scale).round().astype(int)
    cv2.rectangle(out, (x0, y0), (x1, y1), (255, 255, 0), 1)
    origin, tips = axis_endpoints(record)
    for tip, color in zip(tips, AXIS_COLORS_BGR):
        start = tuple(int(c) for c in (origin * scale).round())
        end = tuple(int(c) for c in (tip * scale).round())
        cv2.arrowedLine(out, start, end, color, 2, tipLength=0.15)
    for name, (u, v), visible in zip(record.keypoint_names, record.keypoints_2d, record.visible):
        index = names.index(name) if names and name in names else record.keypoint_names.index(name)
        point = (int(round(u * scale)), int(round(v * scale)))
        color = keypoint_color(index)
        cv2.circle(out, point, 4, color, -1 if visible else 1, lineType=cv2.LINE_AA)
        label = f"{index}:{name}" if show_names else str(index)
        cv2.putText(out, label, (point[0] + 4, point[1] - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.33, color, 1,
                    cv2.LINE_AA)
    title = f"{record.category} {sum(record.visible)}/{record.num_keypoints} visible"
    title += " trunc" if record.truncated else ""
    title += " occl" if record.occluded else ""
    (width, height), _ = cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
    cv2.rectangle(out, (0, 0), (width + 6, height + 8), (0, 0, 0), -1)
    cv2.putText(out, title, (3, height + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def pick_records(records: list[SampleRecord], n: int) -> list[SampleRecord]:
    """Up to ``n`` records, round-robin over categories (in order of first appearance), in file order."""
    by_category: dict[str, list[SampleRecord]] = {}
    for record in records:
        by_category.setdefault(record.category, []).append(record)
    picked, depth = [], 0
    while len(picked) < n and any(depth < len(v) for v in by_category.values()):
        picked += [v[depth] for v in by_category.values() if depth < len(v)][: n - len(picked)]
        depth += 1
    return picked


def load_cache_records(cache: Path, split: str) -> list[SampleRecord]:
    """Records of ``split`` ("all" = every split file present) from a cache folder."""
    splits = SPLITS if split == "all" else (split,)
    files = [cache / f"{s}.jsonl" for s in splits if (cache / f"{s}.jsonl").exists()]
    if not files:
        raise ValueError(f"no annotation files for split {split!r} in {cache}; generate the cache first")
    return [r for f in files for r in read_records(str(f))]


def _fit_tile(image: np.ndarray, tile: int) -> np.ndarray:
    """Crop or pad (dark grey) an image to tile x tile pixels."""
    out = np.full((tile, tile, 3), 40, np.uint8)
    h, w = min(tile, image.shape[0]), min(tile, image.shape[1])
    out[:h, :w] = image[:h, :w]
    return out


def contact_sheet(cache, n: int = 24, columns: int = 6, tile: int = 256, split: str = "all",
                  show_names: bool = False) -> np.ndarray:
    """The contact sheet image (BGR uint8) of ``n`` samples of a cache folder."""
    cache = Path(cache)
    records = pick_records(load_cache_records(cache, split), n)
    if not records:
        raise ValueError(f"{cache} has no samples in split {split!r}")
    templates = load_templates(cache / "templates.json") if (cache / "templates.json").exists() else {}
    tiles = []
    for record in records:
        image = cv2.imread(str(cache / record.image_path), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"cannot read image {cache / record.image_path}")
        names = templates[record.category].names if record.category in templates else None
        scaled = draw_record(image, record, names, tile / max(image.shape[:2]), show_names)
        tiles.append(_fit_tile(scaled, tile))
    columns = min(columns, len(tiles))  # a single short row is not padded
    while len(tiles) % columns:
        tiles.append(np.full((tile, tile, 3), 40, np.uint8))
    rows = [np.hstack(tiles[i:i + columns]) for i in range(0, len(tiles), columns)]
    return np.vstack(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Contact sheet of cached samples with keypoints and axes.")
    parser.add_argument("--cache", required=True, help="cache folder written by training.synthetic.generate")
    parser.add_argument("--out", default="docs/samples.png", help="output PNG path")
    parser.add_argument("--n", type=int, default=24, help="number of samples")
    parser.add_argument("--columns", type=int, default=6, help="tiles per row")
    parser.add_argument("--tile", type=int, default=256, help="tile side in pixels")
    parser.add_argument("--split", default="all", choices=("all",) + SPLITS, help="split to draw from")
    parser.add_argument("--names", action="store_true", help="label keypoints with id:name instead of id")
    args = parser.parse_args(argv)
    if args.n < 1 or args.columns < 1 or args.tile < 32:
        print("error: --n and --columns must be >= 1 and --tile >= 32", file=sys.stderr)
        return 2
    try:
        sheet = contact_sheet(args.cache, args.n, args.columns, args.tile, args.split, args.names)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(args.out, sheet):
        print(f"error: could not write {args.out}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} ({sheet.shape[1]}x{sheet.shape[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
