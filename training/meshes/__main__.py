"""CLI: ``python -m training.meshes --out data/meshes --sources
torcs,redeclipse,morse,flightgear_ai,flightgear_base,crrcsim`` (see the package doc)."""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

from training.meshes.labels import MODELS_CSV, read_models
from training.meshes.pipeline import build_source, write_index
from training.meshes.sources import SOURCES, parse_sources


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Fetch, convert and normalise real registry meshes.")
    parser.add_argument("--out", default="data/meshes", help="output folder (debs/, raw/, obj/, models.jsonl)")
    parser.add_argument("--sources", default="torcs,redeclipse,morse,flightgear_ai,flightgear_base,crrcsim",
                        help=f"comma-separated sources, of: {', '.join(SOURCES)}")
    parser.add_argument("--models", default=str(MODELS_CSV), help="the reviewed model table (CSV)")
    parser.add_argument("--sheets", default="docs",
                        help="folder for the contact sheets meshes_<source>.png; empty to skip them")
    args = parser.parse_args(argv)
    rows = read_models(args.models)
    out = Path(args.out)
    for source in parse_sources(args.sources):
        sheet = Path(args.sheets) / f"meshes_{source.name}.png" if args.sheets else None
        entries = build_source(source, rows, out, sheet)
        index = write_index(out, entries)
        counts = Counter((e["category"], e["split"]) for e in entries)
        summary = ", ".join(f"{c} {s} {n}" for (c, s), n in sorted(counts.items()))
        print(f"{source.name}: {len(entries)} meshes ({summary}) -> {index}" + (f", {sheet}" if sheet else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
