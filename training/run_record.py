"""The training chain's committed record: each run's small text files, kept in the repo under ``docs/campaign``.

Run directories (``runs/NAME``: checkpoints, logs) are ignored by git and live only on the machine that trained,
but the model card adds up the whole ``--init-from`` chain behind the shipped model and draws its validation
curves. So ``make model-card`` saves, for every run of the chain found on this machine, ``config.json``,
``summary.json``, ``val_log.csv``, ``train_log.csv`` and ``data_manifest.json`` (the training data's manifest,
from which the card describes the data) to ``docs/campaign/NAME/``
(``python -m training.run_record --chain runs/lite0_d4``), and the card and ``training.val_curve`` read a run's
file from its directory when it is here, else from that record (``run_file``). A later machine then continues the
chain from the shipped model (``training.onnx_import``) and still writes the whole card.
"""

from __future__ import annotations

import argparse
import os
import shutil

RECORD_DIR = "docs/campaign"
RECORD_FILES = ("config.json", "summary.json", "val_log.csv", "train_log.csv", "data_manifest.json")
MAX_FILE_BYTES = 2 * 1024 * 1024  # a run's logs are a few hundred rows; anything bigger is not a run's record


def record_path(run: str, record_dir: str = RECORD_DIR) -> str:
    """The record folder of run directory ``run``: ``record_dir/<its name>``."""
    return os.path.join(record_dir, os.path.basename(os.path.normpath(run)))


def run_file(run: str, name: str, record_dir: str = RECORD_DIR) -> str:
    """Path of file ``name`` of run ``run``: in the run directory when it is there, else in its record (which
    may not exist either: callers report the missing file)."""
    local = os.path.join(run, name)
    return local if os.path.exists(local) else os.path.join(record_path(run, record_dir), name)


def save_record(runs: list[str], record_dir: str = RECORD_DIR) -> list[str]:
    """Copy the record files present in each run directory of ``runs`` to its record folder; returns the paths
    written. A run with no directory on this machine keeps the record it has."""
    written = []
    for run in runs:
        if not os.path.isdir(run):
            continue
        folder = record_path(run, record_dir)
        for name in RECORD_FILES:
            source = os.path.join(run, name)
            if not os.path.isfile(source):
                continue
            if os.path.getsize(source) > MAX_FILE_BYTES:
                raise SystemExit(f"run_record: {source} is {os.path.getsize(source)} bytes, over "
                                 f"{MAX_FILE_BYTES}: not a run's log")
            os.makedirs(folder, exist_ok=True)
            shutil.copyfile(source, os.path.join(folder, name))
            written.append(os.path.join(folder, name))
    return written


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m training.run_record", description=__doc__.split("\n\n")[0])
    p.add_argument("--chain", action="append", default=[], required=True,
                   help="run directory: save it and every run it descends from through --init-from (repeatable)")
    p.add_argument("--record-dir", default=RECORD_DIR, help=f"where the records live (default {RECORD_DIR})")
    args = p.parse_args(argv)
    from training.model_card import run_chain

    runs = list(dict.fromkeys(r for c in args.chain for r in run_chain(c, args.record_dir)))
    written = save_record(runs, args.record_dir)
    print(f"run_record: {len(runs)} runs in the chain, {len(written)} files saved under {args.record_dir}")


if __name__ == "__main__":
    main()
