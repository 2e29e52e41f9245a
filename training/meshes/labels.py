"""The reviewed per-model table ``training/meshes/models.csv``: category, up / front axes, symmetry and split.

One row per mesh: ``id`` (unique, "<source>/<name>"), ``source`` (a ``sources`` name), ``path`` (the file inside
the package, as extracted under ``raw/<source>/``), ``object`` (the top-level node of a scene file, else empty),
``category`` (a ``training.synthetic.categories`` name), ``up`` and ``front`` (the file-frame axes, "+x" / "-z"
..., that point up and that the object's front faces; checked by eye on the contact sheets), ``symmetry``
(``starmap_ros.core.symmetry`` text form), ``split`` (train / test) and a free ``note``.

Split rule (whole meshes held out): within each source, models are ranked by the CRC-32 of their id and the
first ceil(10 %) (at least one) are "test". The table stores the result so it can be read and reviewed; loading
checks that it still matches the rule, so editing the table cannot silently move meshes between splits.
"""

from __future__ import annotations

import csv
import math
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from starmap_ros.core.symmetry import Symmetry
from training.synthetic.categories import CATEGORIES

MODELS_CSV = Path(__file__).with_name("models.csv")
COLUMNS = ("id", "source", "path", "object", "category", "up", "front", "symmetry", "split", "note")
AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
TEST_FRACTION = 0.1


@dataclass(frozen=True)
class ModelRow:
    """One reviewed model (see the module doc for the fields)."""

    id: str
    source: str
    path: str
    object: str
    category: str
    up: str
    front: str
    symmetry: Symmetry
    split: str
    note: str = ""

    def __post_init__(self) -> None:
        where = f"models.csv row {self.id!r}"
        if self.category not in CATEGORIES:
            raise ValueError(f"{where}: category {self.category!r} unknown; use one of {sorted(CATEGORIES)}")
        if self.up not in AXES or self.front not in AXES:
            raise ValueError(f"{where}: up {self.up!r} and front {self.front!r} must be among {AXES}")
        if self.up[1] == self.front[1]:
            raise ValueError(f"{where}: up {self.up} and front {self.front} must be different axes")
        if self.split not in ("train", "test"):
            raise ValueError(f"{where}: split {self.split!r} must be train or test")


def parse_row(fields: dict[str, str]) -> ModelRow:
    """A ModelRow from one CSV dict (strings); symmetry parsed with ``Symmetry.from_text``."""
    missing = [c for c in COLUMNS if c not in fields]
    if missing:
        raise ValueError(f"models.csv row {fields.get('id')!r} lacks columns {missing}")
    values = {c: (fields[c] or "").strip() for c in COLUMNS}
    values["symmetry"] = Symmetry.from_text(values["symmetry"] or "none")
    return ModelRow(**values)


def held_out_ids(ids: Iterable[str], fraction: float = TEST_FRACTION) -> set[str]:
    """The split rule: the ids (of one source) held out as test, ceil(fraction * n) of them, at least one."""
    ranked = sorted(set(ids), key=lambda i: (zlib.crc32(i.encode()), i))
    return set(ranked[:max(1, math.ceil(fraction * len(ranked)))]) if ranked else set()


def rule_splits(rows: Iterable[ModelRow]) -> dict[str, str]:
    """id -> "train" / "test" by the split rule, per source."""
    by_source: dict[str, list[str]] = {}
    for row in rows:
        by_source.setdefault(row.source, []).append(row.id)
    out = {}
    for ids in by_source.values():
        held = held_out_ids(ids)
        out.update({i: "test" if i in held else "train" for i in ids})
    return out


def read_models(path=MODELS_CSV, check_split: bool = True) -> list[ModelRow]:
    """All rows of the table; ValueError on duplicate ids or (``check_split``) splits off the rule."""
    with open(path, newline="") as handle:
        rows = [parse_row(r) for r in csv.DictReader(row for row in handle if not row.startswith("#"))]
    ids = [r.id for r in rows]
    duplicates = sorted({i for i in ids if ids.count(i) > 1})
    if duplicates:
        raise ValueError(f"{path}: duplicate model ids {duplicates}")
    if check_split:
        wrong = [r.id for r in rows if rule_splits(rows)[r.id] != r.split]
        if wrong:
            raise ValueError(f"{path}: split of {wrong} differs from the rule (labels.held_out_ids); "
                             f"set it to what labels.rule_splits gives")
    return rows
