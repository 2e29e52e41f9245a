"""What a GPU link of the training chain carries to the device machine (``make gpu-pack``; issue 15, point 5).

    python -m training.gpu_pack pack --checkpoint runs/lite0_d7_224/last.pt --out gpu_pack \
        --generate-flags "..." --train-flags "..."          # make gpu-pack fills both from the Makefile
    python -m training.gpu_pack import --results DIR --out runs/lite0_g1_224   # make gpu-import
    python -m training.gpu_pack slim SRC.pt DST.pt                              # (the device script's last step)

The device machine reaches no registry: it cannot run ``make meshes`` (apt-get download) nor install the Lite0
wheel, and the files that travel with the working tree are limited to 64 MiB in all. So this writes, into the
ignored folder --out:

- ``init.pt``: the checkpoint's weights and configs without the optimiser state (``--init-from`` reads only
  the weights; about half the size);
- ``meshes.tar.gz``: ``models.jsonl`` with only the models of ``--split`` (the train split: the held-out real
  meshes never leave this machine) and their ``.obj`` / ``.mtl`` files, paths as in models.jsonl;
- ``generate_flags.txt`` / ``train_flags.txt``: the data generator's and training.train's flags of the link
  (the Makefile's, so the device trains the chain's recipe on the chain's data);
- ``pack.json``: what is in it (sha256 and size of each file), the train / val records' sha256 of --data (the
  device script compares the data it generates with them) and the total, checked against the limit with the
  working tree's size.

``training/gpu_link.sh`` on the device unpacks it, generates the campaign's data, trains and exports; its
files come back to this machine, and ``import`` makes a run folder of them: the checkpoint, the exported model,
the logs, and a ``config.json`` whose ``init_from`` names the checkpoint the pack was made from (here), so the
model card follows the chain through the GPU link.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import torch

from training.checkpoint import load_checkpoint, save_checkpoint

DEVICE_TREE_LIMIT = 64 * 2**20  # bytes: the working tree and carried paths that travel to the device machine
RECORD_SPLITS = ("train", "val")
# what training/gpu_link.sh brings back (at most 8 files come back from the device)
RESULT_FILES = ("last.pt", "model.onnx", "config.json", "summary.json", "train_log.csv", "val_log.csv",
                "data_manifest.json", "log.txt")


def sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def slim_checkpoint(src: Path, dst: Path) -> dict:
    """Write ``src`` without its optimiser state to ``dst``; returns the checkpoint's model_config."""
    checkpoint = load_checkpoint(str(src))
    save_checkpoint(str(dst), {**checkpoint, "optimizer": None})
    return checkpoint["model_config"]


def split_models(meshes: Path, split: str) -> list[dict]:
    """The models.jsonl entries of ``split``; each one's .obj (and .mtl beside it) must exist."""
    listing = meshes / "models.jsonl"
    if not listing.is_file():
        raise SystemExit(f"--meshes {meshes}: no models.jsonl; run make meshes first")
    models = [json.loads(line) for line in listing.read_text(encoding="utf-8").splitlines() if line.strip()]
    chosen = [m for m in models if m.get("split") == split]
    if not chosen:
        raise SystemExit(f"--meshes {meshes}: no model of split {split!r} in models.jsonl")
    missing = [m["obj"] for m in chosen if not Path(m["obj"]).is_file()]
    if missing:
        raise SystemExit(f"--meshes {meshes}: {len(missing)} mesh files missing (first {missing[0]}); "
                         "run make meshes again")
    return chosen


def write_mesh_archive(models: list[dict], meshes: Path, dst: Path) -> int:
    """models.jsonl (these models only) and their mesh files into the gzip tar ``dst``, members named relative
    to ``meshes`` (extract with ``tar xzf dst -C <meshes folder>``); returns the number of files."""
    listing = "".join(json.dumps(m) + "\n" for m in models).encode("utf-8")
    files = sorted({Path(m["obj"]) for m in models} | {Path(m["obj"]).with_suffix(".mtl") for m in models})
    files = [f for f in files if f.is_file()]
    with tarfile.open(dst, "w:gz") as tar:
        info = tarfile.TarInfo("models.jsonl")
        info.size = len(listing)
        tar.addfile(info, io.BytesIO(listing))
        for f in files:
            tar.add(f, arcname=str(f.resolve().relative_to(meshes.resolve())))
    return len(files) + 1


def working_tree_bytes() -> int:
    """Bytes of the tracked and untracked-not-ignored files of the repository here (what travels besides
    the carried paths)."""
    names = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                           capture_output=True, check=True).stdout.split(b"\0")
    return sum(Path(n.decode()).stat().st_size for n in names if n and Path(n.decode()).is_file())


def pack(args: argparse.Namespace) -> int:
    out, meshes = Path(args.out), Path(args.meshes)
    out.mkdir(parents=True, exist_ok=True)
    model_config = slim_checkpoint(Path(args.checkpoint), out / "init.pt")
    count = write_mesh_archive(split_models(meshes, args.split), meshes, out / "meshes.tar.gz")
    (out / "generate_flags.txt").write_text(args.generate_flags.strip() + "\n", encoding="utf-8")
    (out / "train_flags.txt").write_text(args.train_flags.strip() + "\n", encoding="utf-8")
    records = {s: sha256(Path(args.data) / f"{s}.jsonl") for s in RECORD_SPLITS
               if (Path(args.data) / f"{s}.jsonl").is_file()}
    files = {name: {"sha256": sha256(out / name), "bytes": (out / name).stat().st_size}
             for name in ("init.pt", "meshes.tar.gz")}
    pack_bytes = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    tree = working_tree_bytes()
    summary = {"checkpoint": args.checkpoint, "model_config": model_config, "mesh_files": count, "files": files,
               "records_sha256": records, "pack_bytes": pack_bytes, "working_tree_bytes": tree,
               "torch": torch.__version__}
    (out / "pack.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    total = tree + pack_bytes
    print(f"{out}: init.pt {files['init.pt']['bytes'] / 2**20:.1f} MiB, meshes.tar.gz "
          f"{files['meshes.tar.gz']['bytes'] / 2**20:.1f} MiB ({count} files); with the working tree "
          f"{total / 2**20:.1f} MiB of the device's {DEVICE_TREE_LIMIT / 2**20:.0f} MiB")
    if total > DEVICE_TREE_LIMIT:
        print(f"error: {total / 2**20:.1f} MiB would not travel (limit {DEVICE_TREE_LIMIT / 2**20:.0f} MiB)",
              file=sys.stderr)
        return 1
    return 0


def import_results(args: argparse.Namespace) -> int:
    """Copy the device's files into --out; config.json's init_from becomes the pack's checkpoint (here)."""
    results, out = Path(args.results), Path(args.out)
    missing = [name for name in RESULT_FILES if not (results / name).is_file()]
    if missing:
        print(f"error: --results {results} lacks {', '.join(missing)}: the device run did not finish "
              f"(see its log.txt)", file=sys.stderr)
        return 1
    origin = json.loads((Path(args.pack) / "pack.json").read_text(encoding="utf-8"))["checkpoint"]
    out.mkdir(parents=True, exist_ok=True)
    for name in RESULT_FILES:
        shutil.copyfile(results / name, out / name)
    config = json.loads((out / "config.json").read_text(encoding="utf-8"))
    config["train"]["init_from_device"] = config["train"].get("init_from")
    config["train"]["init_from"] = origin
    (out / "config.json").write_text(json.dumps(config, indent=2) + "\n", encoding="utf-8")
    load_checkpoint(str(out / "last.pt"))  # a clear error now rather than at the first evaluation
    print(f"{out}: the GPU link's run (init_from {origin}); evaluate {out / 'model.onnx'}")
    return 0


def slim(args: argparse.Namespace) -> int:
    slim_checkpoint(Path(args.src), Path(args.dst))
    print(f"{args.dst}: {Path(args.dst).stat().st_size / 2**20:.1f} MiB (without the optimiser state)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m training.gpu_pack", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    p = commands.add_parser("pack", help="write the folder the device run carries")
    p.add_argument("--checkpoint", required=True, help="training checkpoint the GPU link starts from "
                   "(--init-from), e.g. runs/lite0_d7_224/last.pt")
    p.add_argument("--meshes", default="data/meshes", help="make meshes' folder (models.jsonl, obj/)")
    p.add_argument("--split", default="train", choices=("train",),
                   help="real-mesh split to carry (only train: held-out meshes stay here)")
    p.add_argument("--data", default="data/synthetic/campaign_dense",
                   help="the campaign's data folder here, whose train / val records the device compares with")
    p.add_argument("--generate-flags", required=True, help="training.synthetic.generate flags of the link's data")
    p.add_argument("--train-flags", required=True, help="training.train flags of the link (no --data, --out, "
                   "--init-from, --time-budget-minutes, --device: the device script sets them)")
    p.add_argument("--out", default="gpu_pack", help="folder to write (ignored by git; carry it)")
    p.set_defaults(func=pack)
    i = commands.add_parser("import", help="make a run folder of the files the device run brought back")
    i.add_argument("--results", required=True, help="folder holding the device's files (the run tool's files_at)")
    i.add_argument("--pack", default="gpu_pack", help="the pack the device run carried (for its checkpoint)")
    i.add_argument("--out", required=True, help="run folder to create, e.g. runs/lite0_g1_224")
    i.set_defaults(func=import_results)
    s = commands.add_parser("slim", help="a checkpoint without its optimiser state (the device's last.pt)")
    s.add_argument("src", help="checkpoint to read")
    s.add_argument("dst", help="checkpoint to write")
    s.set_defaults(func=slim)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
