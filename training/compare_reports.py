"""Paired comparison of two models evaluated on the same objects: is the candidate's accuracy gain real?

``python -m training.compare_reports --base reports/cmp_shipped --candidate reports/cmp_d5_192`` reads the
``objects.jsonl`` that ``training.evaluate`` wrote for each model, matches the objects by (data, split, image), and
per split prints Acc@pi/6 of both, their difference, and the difference's paired standard error. Both models saw the
same objects, so the noise of the difference comes only from the objects on which exactly one of them is right
(the discordant pairs, McNemar): SE = sqrt(b + c) / n, where b objects are right for the base only and c for the
candidate only. A difference of about two standard errors or more is unlikely to be the objects' luck. The median
errors (degrees) are printed beside, for the precision the threshold hides. The SE treats objects as independent:
views of one real mesh are not, so on the real-mesh splits it is a lower bound (``training.realmesh_summary`` gives
mesh-clustered errors).

Errors are the report's geodesic rotation errors (radians in the file) of one solver (``predicted/depth`` by
default), symmetry-aware (``sym_errors``) unless ``--plain``; an object without a solution counts as pi. Pooled
reports (``--base`` repeated) may hold the same split name for different data (the procedural ``test`` of two
caches): such a split gets one row per data folder, labelled ``split (folder)``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class PairedSplit:
    """One split's paired comparison. Accuracies are fractions; ``se`` is the paired SE of ``diff``; errors deg."""

    split: str
    n: int
    base_acc: float
    candidate_acc: float
    base_only: int
    candidate_only: int
    base_median_deg: float
    candidate_median_deg: float

    @property
    def diff(self) -> float:
        return self.candidate_acc - self.base_acc

    @property
    def se(self) -> float:
        return math.sqrt(self.base_only + self.candidate_only) / self.n

    @property
    def z(self) -> float:
        return self.diff / self.se if self.se > 0 else 0.0


def report_data(report_dir: str | Path) -> str:
    """The data folder a report was evaluated on (``report.json``'s ``data``; "" for a report without one)."""
    path = Path(report_dir) / "report.json"
    return str(json.loads(path.read_text(encoding="utf-8")).get("data", "")) if path.is_file() else ""


def load_errors(report_dir: str | Path, solver: str = "predicted/depth", symmetric: bool = True) -> dict:
    """{(split, image): error in radians} from ``report_dir/objects.jsonl``; no solution counts as pi. Objects
    without a valid ground-truth viewpoint are left out, as the report's tables leave them out. With several data
    folders pooled, ``pooled_errors`` labels the splits."""
    path = Path(report_dir) / "objects.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path}: not found; evaluate the model first (python -m training.evaluate --out "
                         f"{report_dir} ...)")
    key = "sym_errors" if symmetric else "errors"
    errors = {}
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        record = json.loads(line)
        if not record.get("viewpoint_valid", True):
            continue
        values = record.get(key)
        if not isinstance(values, dict) or solver not in values:
            have = sorted(values) if isinstance(values, dict) else "none"
            raise SystemExit(f"{path}:{number}: no {key}[{solver!r}]; solvers here: {have} (--solver, --plain)")
        value = values[solver]
        errors[(record["split"], record["image"])] = math.pi if value is None else float(value)
    return errors


def pooled_errors(reports, solver: str = "predicted/depth", symmetric: bool = True) -> dict:
    """{(split label, image): error} over several reports: the label is the split, or ``split (folder)`` where
    the same split comes from more than one data folder (their images would otherwise share keys)."""
    loaded = [(os.path.basename(os.path.normpath(report_data(r))) or str(r), load_errors(r, solver, symmetric))
              for r in reports]
    folders: dict[str, set] = {}
    for folder, errors in loaded:
        for split, _ in errors:
            folders.setdefault(split, set()).add(folder)
    pooled = {}
    for folder, errors in loaded:
        for (split, image), value in errors.items():
            label = split if len(folders[split]) == 1 else f"{split} ({folder})"
            if (label, image) in pooled:
                raise SystemExit(f"{label} {image}: in two of the pooled reports; pool reports of different "
                                 "objects only")
            pooled[(label, image)] = value
    return pooled


def compare_split(split: str, base: dict, candidate: dict, threshold_rad: float) -> PairedSplit:
    """The paired comparison on the objects of ``split`` that both error maps hold (the caller checks they match)."""
    keys = sorted(k for k in base if k[0] == split)
    b = np.array([base[k] for k in keys])
    c = np.array([candidate[k] for k in keys])
    b_right, c_right = b < threshold_rad, c < threshold_rad
    return PairedSplit(
        split=split,
        n=len(keys),
        base_acc=float(b_right.mean()),
        candidate_acc=float(c_right.mean()),
        base_only=int((b_right & ~c_right).sum()),
        candidate_only=int((c_right & ~b_right).sum()),
        base_median_deg=float(np.degrees(np.median(b))),
        candidate_median_deg=float(np.degrees(np.median(c))),
    )


def compare(base: dict, candidate: dict, threshold_rad: float = math.pi / 6) -> list[PairedSplit]:
    """One PairedSplit per split, in order of first appearance; both maps must hold exactly the same objects."""
    if set(base) != set(candidate):
        only_base, only_cand = len(set(base) - set(candidate)), len(set(candidate) - set(base))
        raise SystemExit(f"the two reports hold different objects ({only_base} only in --base, {only_cand} only in "
                         "--candidate): evaluate both models on the same --data and --split")
    splits = list(dict.fromkeys(k[0] for k in base))
    return [compare_split(s, base, candidate, threshold_rad) for s in splits]


def markdown(rows: list[PairedSplit], base_name: str, candidate_name: str, threshold_deg: float) -> str:
    t = f"{threshold_deg:g} deg"
    lines = [f"| split | n | base Acc@{t} | candidate Acc@{t} | difference (points) | paired SE | z | "
             "right for base only / candidate only | MedErr base / candidate (deg) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r.split} | {r.n} | {r.base_acc:.3f} | {r.candidate_acc:.3f} | {100 * r.diff:+.1f} | "
                     f"{100 * r.se:.1f} | {r.z:+.1f} | {r.base_only} / {r.candidate_only} | "
                     f"{r.base_median_deg:.1f} / {r.candidate_median_deg:.1f} |")
    return f"Base `{base_name}`, candidate `{candidate_name}`.\n\n" + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m training.compare_reports", description=__doc__.split("\n\n")[0])
    p.add_argument("--base", action="append", required=True,
                   help="report directory of the base model (training.evaluate --out); repeat to pool several "
                        "(e.g. the procedural and the real-mesh reports)")
    p.add_argument("--candidate", action="append", required=True,
                   help="report directory of the candidate, one per --base, on the same objects")
    p.add_argument("--threshold-deg", type=float, default=30.0, help="accuracy threshold in degrees (pi/6 = 30)")
    p.add_argument("--solver", default="predicted/depth", help="which solver's error (report key)")
    p.add_argument("--plain", action="store_true", help="the plain error instead of the symmetry-aware one")
    p.add_argument("--out", default=None, help="also write the table to this markdown file")
    args = p.parse_args(argv)
    if len(args.base) != len(args.candidate):
        p.error(f"{len(args.base)} --base against {len(args.candidate)} --candidate: give one candidate per base")
    base = pooled_errors(args.base, args.solver, not args.plain)
    candidate = pooled_errors(args.candidate, args.solver, not args.plain)
    rows = compare(base, candidate, math.radians(args.threshold_deg))
    text = markdown(rows, ", ".join(args.base), ", ".join(args.candidate), args.threshold_deg)
    print(text, end="")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
