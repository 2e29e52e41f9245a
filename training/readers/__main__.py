"""Convert a Pascal3D+ or ObjectNet3D release into a JSON-lines record file (``training.records`` format).

    python -m training.readers pascal3d /data/PASCAL3D+_release1.1 --out data/pascal3d.jsonl
    python -m training.readers objectnet3d /data/ObjectNet3D --out data/objectnet3d.jsonl --splits train val

Image paths in the output are relative to the release root: pass that root to ``StarMapDataset``.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

from training.records import write_records

from .objectnet3d import SPLITS as OBJECTNET3D_SPLITS
from .objectnet3d import read_objectnet3d
from .pascal3d import PASCAL3D_CATEGORIES, read_pascal3d


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m training.readers", description=__doc__.splitlines()[0])
    parser.add_argument("dataset", choices=("pascal3d", "objectnet3d"), help="which release layout to read")
    parser.add_argument("root", type=Path, help="the release folder (holding Annotations/, CAD/, Images/)")
    parser.add_argument("--out", type=Path, required=True, help="output JSON-lines file, one record per line")
    parser.add_argument("--categories", nargs="+", default=None,
                        help="categories to read (default: Pascal3D+'s 12, or every ObjectNet3D class)")
    parser.add_argument("--splits", nargs="+", default=None,
                        help="splits to keep (pascal3d: train test [val]; objectnet3d: train val test)")
    parser.add_argument("--imagenet-val-split", choices=("train", "val"), default="train",
                        help="pascal3d only: ImageNet val goes to train (StarMap protocol) or to a val split")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.root.is_dir():
        print(f"error: release folder {args.root} does not exist", file=sys.stderr)
        return 2
    skipped: Counter = Counter()
    try:
        if args.dataset == "pascal3d":
            records = read_pascal3d(args.root, categories=args.categories or PASCAL3D_CATEGORIES,
                                    splits=args.splits, imagenet_val_split=args.imagenet_val_split,
                                    skipped=skipped, progress=True)
        else:
            records = read_objectnet3d(args.root, splits=args.splits or OBJECTNET3D_SPLITS,
                                       categories=args.categories, skipped=skipped, progress=True)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_records(str(args.out), records)
    per_split = Counter(r.split for r in records)
    print(f"wrote {len(records)} records to {args.out}: " + ", ".join(f"{k} {v}" for k, v in sorted(per_split.items())))
    if skipped:
        print("skipped objects: " + ", ".join(f"{k} {v}" for k, v in sorted(skipped.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
