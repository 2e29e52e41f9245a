"""The run directory's CSV logs: ``train_log.csv`` (loss terms per logging interval) and ``val_log.csv``
(validation loss and viewpoint figures), one row per logging step or validation, rank 0 only.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable
from typing import Any

from training.losses import TERM_NAMES

TRAIN_LOG_COLUMNS = ("step", "stage", "epoch", "lr", *TERM_NAMES, "images_per_s", "elapsed_s")
VAL_LOG_COLUMNS = (
    "step",
    "stage",
    *(f"val_{t}" for t in TERM_NAMES),
    "acc_pi6",
    "acc_pi18",
    "med_err_deg",
    "n_failed",
    "n",
    "elapsed_s",
)


class CsvLog:
    """Appends rows of named values to a CSV file, writing the header when the file is new or empty."""

    def __init__(self, path: str, columns: Iterable[str]):
        self.path = path
        self.columns = list(columns)
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        if not os.path.exists(path) or os.path.getsize(path) == 0:
            with open(path, "w", newline="", encoding="utf-8") as f:
                csv.writer(f).writerow(self.columns)

    def drop_rows_after(self, step: int) -> None:
        """Remove rows whose ``step`` exceeds ``step`` (a resumed run rewrites what came after its checkpoint)."""
        with open(self.path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
        if not rows or "step" not in rows[0]:
            return
        column = rows[0].index("step")
        kept = [rows[0]] + [r for r in rows[1:] if r and int(float(r[column])) <= step]
        with open(self.path, "w", newline="", encoding="utf-8") as f:
            csv.writer(f).writerows(kept)

    def write(self, row: dict[str, Any]) -> None:
        unknown = set(row) - set(self.columns)
        if unknown:
            raise ValueError(f"CsvLog {self.path}: unknown columns {sorted(unknown)}")
        with open(self.path, "a", newline="", encoding="utf-8") as f:
            csv.writer(f).writerow([_format_cell(row.get(c, "")) for c in self.columns])


def _format_cell(value: Any) -> Any:
    return f"{value:.6g}" if isinstance(value, float) else value
