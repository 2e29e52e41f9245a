"""Validation accuracy against training time, one curve per run (issue 15: "the curve of validation accuracy
against training time for each run").

    python -m training.val_curve --run runs/lite0_c1 --run runs/cpu_small_ft --out docs/val_curves.png
    python -m training.val_curve --chain runs/lite0_d2 --out docs/val_curves.png   # the run and its ancestors

Each run directory's ``val_log.csv`` (written by ``training.engine``: one row per validation, ``elapsed_s`` wall
seconds since that run started, ``acc_pi6`` the plain Acc@pi/6 and ``med_err_deg`` the plain median rotation
error in degrees on the run's validation subset) gives one curve. A run started with ``--init-from`` from another
listed run is drawn after it: its times are shifted by the parent's total wall time (``summary.json``), so a chain
reads as one curve over the whole campaign. A run not on this machine is read from the chain's committed record
(``training.run_record``). Written: the PNG (Acc@pi/6 and MedErr against hours) and, beside it,
a CSV of every plotted point.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (backend first)

from training.run_record import RECORD_DIR, run_file  # noqa: E402


@dataclass(frozen=True)
class Curve:
    """One run's validation points: name, hours since the chain started (N,), Acc@pi/6 (N,), MedErr deg (N,)."""

    name: str
    hours: tuple[float, ...]
    acc_pi6: tuple[float, ...]
    med_err_deg: tuple[float, ...]


def _read_json(path: str) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        return {}


def _parent(run: str, record_dir: str) -> str | None:
    init = _read_json(run_file(run, "config.json", record_dir)).get("train", {}).get("init_from")
    return os.path.normpath(os.path.dirname(init)) if init else None


def _wall_s(run: str, record_dir: str) -> float:
    return float(_read_json(run_file(run, "summary.json", record_dir)).get("wall_time_s", 0.0))


def chain_offset_s(run: str, runs: set[str], record_dir: str = RECORD_DIR) -> float:
    """Wall seconds of the listed runs ``run`` descends from through ``--init-from`` (0 for a root run)."""
    offset, parent, seen = 0.0, _parent(run, record_dir), {run}
    while parent is not None and parent in runs and parent not in seen:
        offset += _wall_s(parent, record_dir)
        seen.add(parent)
        parent = _parent(parent, record_dir)
    return offset


def read_curve(run: str, offset_s: float = 0.0, record_dir: str = RECORD_DIR) -> Curve:
    """The run's ``val_log.csv`` (from its directory, else its committed record) as a Curve, times shifted by
    ``offset_s`` seconds; SystemExit if missing."""
    path = run_file(run, "val_log.csv", record_dir)
    if not os.path.exists(path):
        raise SystemExit(f"val_curve: {path} does not exist; pass a run directory written by training.train")
    with open(path, encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    return Curve(os.path.basename(os.path.normpath(run)),
                 tuple((offset_s + float(r["elapsed_s"])) / 3600.0 for r in rows),
                 tuple(float(r["acc_pi6"]) for r in rows), tuple(float(r["med_err_deg"]) for r in rows))


def plot_curves(curves: list[Curve], out: str) -> None:
    """Acc@pi/6 (left) and MedErr (right) against hours, one line per curve, to ``out`` (PNG)."""
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    for c in curves:
        left.plot(c.hours, c.acc_pi6, marker=".", label=c.name)
        right.plot(c.hours, c.med_err_deg, marker=".", label=c.name)
    left.set(xlabel="training wall time (h)", ylabel="val Acc@pi/6 (plain)", ylim=(0, 1))
    right.set(xlabel="training wall time (h)", ylabel="val MedErr (deg, plain)")
    for ax in (left, right):
        ax.grid(alpha=0.3)
    left.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


def write_points(curves: list[Curve], path: str) -> None:
    with open(path, "w", encoding="utf-8", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["run", "hours", "acc_pi6", "med_err_deg"])
        for c in curves:
            writer.writerows([c.name, f"{h:.4f}", f"{a:.4f}", f"{m:.2f}"]
                             for h, a, m in zip(c.hours, c.acc_pi6, c.med_err_deg))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m training.val_curve", description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", action="append", default=[],
                        help="run directory with val_log.csv (repeatable; --init-from children follow parents)")
    parser.add_argument("--chain", action="append", default=[],
                        help="run directory: draws it and every run it descends from through --init-from, first "
                             "run first (repeatable; drawn before the --run directories)")
    parser.add_argument("--out", required=True, help="PNG to write (a .csv of the points is written beside it)")
    parser.add_argument("--record-dir", default=RECORD_DIR,
                        help=f"the chain's committed record, read for runs not on this machine (default {RECORD_DIR})")
    args = parser.parse_args(argv)
    if not args.run and not args.chain:
        parser.error("give at least one --run or --chain directory")
    from training.model_card import run_chain

    listed = [r for c in args.chain for r in run_chain(c, args.record_dir)] + [os.path.normpath(r) for r in args.run]
    runs = list(dict.fromkeys(listed))  # a run named twice is drawn once
    curves = [read_curve(r, chain_offset_s(r, set(runs), args.record_dir), args.record_dir) for r in runs]
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    plot_curves(curves, args.out)
    write_points(curves, os.path.splitext(args.out)[0] + ".csv")
    print(f"wrote {args.out} ({sum(len(c.hours) for c in curves)} points, {len(curves)} runs)")


if __name__ == "__main__":
    main()
