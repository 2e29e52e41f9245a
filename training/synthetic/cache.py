"""The generator's cache folder: its manifest, whether a previous run finished, and clearing its outputs.

A cache (``python -m training.synthetic.generate --out DIR``) holds ``images/``, one ``<split>.jsonl`` per split,
``templates.json`` and ``manifest.json`` (the arguments and per-split figures); a rerun with the same arguments
reuses a complete cache.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from training.records import SPLITS, SampleRecord
from training.synthetic import realmesh


def split_summary(records: list[SampleRecord]) -> dict:
    """Deterministic figures of a split: per-category counts, keypoint counts, visibility, flags."""
    if not records:
        return {"samples": 0}
    counts = [r.num_keypoints for r in records]
    per_category: dict[str, int] = {}
    for r in records:
        per_category[r.category] = per_category.get(r.category, 0) + 1
    return {
        "samples": len(records), "per_category": dict(sorted(per_category.items())),
        "keypoints_min": min(counts), "keypoints_max": max(counts),
        "visible_fraction": round(sum(sum(r.visible) for r in records) / max(sum(counts), 1), 4),
        "truncated_fraction": round(sum(r.truncated for r in records) / len(records), 4),
        "occluded_fraction": round(sum(r.occluded for r in records) / len(records), 4),
    }


def load_manifest(out) -> dict | None:
    """The cache's manifest, or None when there is none (no cache or an interrupted run)."""
    path = Path(out) / "manifest.json"
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc}); delete it or pass --overwrite") from exc


def cache_is_complete(out: Path, manifest: dict) -> bool:
    """True when every split file holds the manifest's count of records and the templates exist."""
    for split, n in manifest["config_counts"].items():  # per output file
        path = out / f"{split}.jsonl"
        if not path.exists() or sum(1 for line in path.open(encoding="utf-8") if line.strip()) != n:
            return False
    return (out / "templates.json").exists()


def clear_outputs(out: Path) -> None:
    """Remove this generator's outputs (and nothing else) from ``out``."""
    shutil.rmtree(out / "images", ignore_errors=True)
    for name in [f"{s}.jsonl" for s in (*SPLITS, *realmesh.REAL_TEST_FILES)] + ["templates.json", "manifest.json"]:
        (out / name).unlink(missing_ok=True)
