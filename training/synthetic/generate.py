"""Generate the synthetic dataset once into a cache folder; reruns with the same arguments reuse it.

    python -m training.synthetic.generate --out data/synthetic/default --train 20000 --val 500 \\
        --test 1000 --novel 1000 --size 256 --seed 0 --workers 2

Layout under ``--out``: ``images/<split>/<index>.png`` (or .jpg), one JSON-lines annotation file per split
(``train.jsonl``, ``val.jsonl``, ``test.jsonl``, ``novel.jsonl``; ``training.records`` format, image paths
relative to the cache root), ``templates.json`` (per-category mean keypoints, ``starmap_ros.core.keypoint_ids``
format) and ``manifest.json`` (the generation config, counts and summary figures), written last: a folder
without a manifest is an interrupted run and is regenerated.

Wide cameras (``--wide-fov-deg LOW HIGH``, off by default): each sample gets a horizontal field of view in that
range and an off-centre object, labelled in the virtual camera of its perspective crop
(``training.synthetic.wide``; records carry ``extra["crop"] = "perspective"`` and R_v). Without the flag the
output, the manifest's config included, is what it always was.

Dense surface targets (``--dense``, off by default): each sample also gets ``images/<split>/<index>_depth.png``,
the object's optical depth as uint16 (``training.dense_targets``; records carry ``extra["depth_image"]`` and
``extra["depth_scale"]``). Without the flag nothing of it is written and the manifest is unchanged.

Real meshes (``--real-meshes DIR``, off by default): ``make meshes``'s meshes with the same randomisation, as
``realmesh.jsonl`` / ``realmesh_novel.jsonl`` (held-out meshes) or appended to train / val (``realmesh``).

Splits: train / val / test cycle through the seen categories, ``novel`` through ``NOVEL_CATEGORIES`` (held
out entirely). ``--extra-categories`` (off by default) adds categories of ``EXTRA_CATEGORIES`` to the train and
val cycles and to templates.json; test and novel stay as they are, so a model trained on them is compared with
the others on the same objects. Every sample has its own random generator seeded by (seed, split, index), so
the output is byte-identical for the same arguments whatever the number of workers. Workers are processes that are
recycled every ``RECYCLE_SAMPLES`` samples, because pybullet keeps memory for every shape it has created.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from training.dense_targets import DEPTH_SCALE, encode_depth
from training.records import SPLITS, SampleRecord, write_records
from training.synthetic import realmesh
from training.synthetic.cache import cache_is_complete, clear_outputs, load_manifest, split_summary
from training.synthetic.categories import EXTRA_CATEGORIES, NOVEL_CATEGORIES, SEEN_CATEGORIES
from training.synthetic.scene import SampleConfig, generate_sample_frame
from training.synthetic.templates import (
    DEFAULT_INSTANCES,
    compute_templates,
    default_template_categories,
    write_templates,
)
from training.synthetic.wide import WideCameraConfig

GENERATOR_VERSION = 1  # bump when the output for the same arguments changes
RECYCLE_SAMPLES = 200
IMAGE_FORMATS = ("png", "jpg")
WIDE_FIELDS = ("wide_fov_deg", "wide_offset", "wide_span")
REAL_FIELDS = ("real_meshes", "real_split", "real_views", "real_val_views")


@dataclass(frozen=True)
class GenerateConfig:
    """What to generate: samples per split, image side in pixels, seed, image format, template instances, and
    optionally wide cameras (``wide_fov_deg`` (low, high) degrees, None = off; ``wide_offset``, ``wide_span``:
    see ``wide.WideCameraConfig``), and optionally real meshes (``real_meshes``: the ``make meshes`` folder,
    None = off; ``real_split``, ``real_views``, ``real_val_views``, ``real_sources``: see ``realmesh``), and
    optionally ``extra_categories`` (names of ``EXTRA_CATEGORIES`` added to train / val; () = off). The manifest
    identifies the real models by their digest (``real_models``), not by ``real_sources``."""

    train: int = 20000
    val: int = 500
    test: int = 1000
    novel: int = 1000
    size: int = 256
    seed: int = 0
    image_format: str = "png"
    template_instances: int = DEFAULT_INSTANCES
    wide_fov_deg: tuple[float, float] | None = None
    wide_offset: float = WideCameraConfig.offset
    wide_span: tuple[float, float] = WideCameraConfig.span
    dense: bool = False
    real_meshes: str | None = None
    real_split: str = "test"
    real_views: int = 10
    real_val_views: int = 1
    real_sources: tuple[str, ...] | None = None
    extra_categories: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        bad = {s: n for s, n in self.counts().items() if n < 0}
        if bad:
            raise ValueError(f"sample counts must be >= 0, got {bad}")
        if self.size < 16:
            raise ValueError(f"--size must be >= 16 pixels, got {self.size}")
        if self.image_format not in IMAGE_FORMATS:
            raise ValueError(f"--format must be one of {IMAGE_FORMATS}, got {self.image_format!r}")
        if self.seed < 0 or self.template_instances < 1:
            raise ValueError("--seed must be >= 0 and --template-instances >= 1")
        unknown = [c for c in self.extra_categories if c not in EXTRA_CATEGORIES]
        if unknown or len(set(self.extra_categories)) != len(self.extra_categories):
            raise ValueError(f"--extra-categories {','.join(self.extra_categories)}: each once, from "
                             f"{','.join(EXTRA_CATEGORIES)}")
        self.sample_config()  # validates the wide-camera options
        self.real_blocks()  # validates the real-mesh options and the mesh table

    def sample_config(self) -> SampleConfig | None:
        """The per-sample config: None (the default scenes) unless wide cameras are on."""
        if self.wide_fov_deg is None:
            return None
        wide = WideCameraConfig(tuple(float(v) for v in self.wide_fov_deg), float(self.wide_offset),
                                tuple(float(v) for v in self.wide_span))
        return SampleConfig(size=self.size, wide=wide)

    def counts(self) -> dict[str, int]:
        """Procedural samples per split."""
        return {"train": self.train, "val": self.val, "test": self.test, "novel": self.novel}

    def real_blocks(self) -> dict:
        """Output split -> (real models, views per model); {} without ``real_meshes``."""
        return realmesh.real_blocks(self.real_meshes, self.real_split, self.real_views, self.real_val_views,
                                    self.real_sources)

    def file_counts(self) -> dict[str, int]:
        """Records per output file (<split>.jsonl): the procedural counts plus the real-mesh views."""
        counts = self.counts()
        for split, (models, views) in self.real_blocks().items():
            counts[split] = counts.get(split, 0) + len(models) * views
        return counts

    def to_json(self) -> dict:
        """The config as stored in the manifest (with the generator version and the category split); the wide
        options only appear when they are on, so default caches keep their manifest."""
        fields = asdict(self)
        fields.pop("real_sources")  # a filter: the real_models digest below says which models were rendered
        if self.wide_fov_deg is None:
            fields = {k: v for k, v in fields.items() if k not in WIDE_FIELDS}
        if not self.dense:
            fields.pop("dense")
        if not self.extra_categories:
            fields.pop("extra_categories")
        if self.real_meshes is None:
            fields = {k: v for k, v in fields.items() if k not in REAL_FIELDS}
        else:
            fields["real_models"] = realmesh.blocks_digest(self.real_blocks())
        fields = json.loads(json.dumps(fields))  # tuples as lists, as they come back from the manifest
        return {**fields, "version": GENERATOR_VERSION, "seen_categories": list(SEEN_CATEGORIES),
                "novel_categories": list(NOVEL_CATEGORIES)}


def split_categories(split: str, extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    """The categories a split draws from: the novel ones for "novel", the seen ones otherwise, followed by
    ``extra`` (``GenerateConfig.extra_categories``) for train and val."""
    if split not in SPLITS:
        raise ValueError(f"split {split!r} not in {SPLITS}")
    if split == "novel":
        return NOVEL_CATEGORIES
    return SEEN_CATEGORIES + tuple(extra) if split in ("train", "val") else SEEN_CATEGORIES


def sample_rng(seed: int, split: str, index: int) -> np.random.Generator:
    """The random generator of sample ``index`` of ``split``: independent of chunking and workers."""
    return np.random.default_rng(np.random.SeedSequence([seed, SPLITS.index(split), index]))


def image_path(split: str, index: int, image_format: str) -> str:
    """The image's path relative to the cache root."""
    return f"images/{split}/{index:06d}.{image_format}"


def render_sample(config: GenerateConfig, split: str, index: int) -> tuple[np.ndarray, SampleRecord]:
    """Sample ``index`` of ``split``: RGB image (size, size, 3) uint8 and its complete record."""
    image, record, _ = render_sample_depth(config, split, index)
    return image, record


def depth_path(split: str, index: int) -> str:
    """The ``--dense`` depth image's path relative to the cache root."""
    return f"images/{split}/{index:06d}_depth.png"


def render_sample_depth(config: GenerateConfig, split: str, index: int
                        ) -> tuple[np.ndarray, SampleRecord, np.ndarray | None]:
    """``render_sample`` and, with ``config.dense``, the object's uint16 depth map (else None). Indexes past the
    split's procedural count are its real-mesh views (``GenerateConfig.file_counts``)."""
    procedural = config.counts().get(split, 0)
    if index < procedural:
        categories = split_categories(split, config.extra_categories)
        image, record, frame = generate_sample_frame(categories[index % len(categories)],
                                                     sample_rng(config.seed, split, index), config.size,
                                                     config.sample_config())
        record = replace(record, split=split)
    else:
        image, record, frame = realmesh.block_view(config.real_blocks(), split, index - procedural, config.seed,
                                                   config.size, config.sample_config())
    record = replace(record, image_path=image_path(split, index, config.image_format))
    if not config.dense:
        return image, record, None
    depth = encode_depth(np.where(frame.labels == 0, frame.depth, np.inf))
    extra = {**record.extra, "depth_image": depth_path(split, index), "depth_scale": DEPTH_SCALE}
    return image, replace(record, extra=extra), depth


def write_image(path: Path, image: np.ndarray) -> None:
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if path.suffix == ".jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    if not cv2.imwrite(str(path), np.ascontiguousarray(image[:, :, ::-1]), params):
        raise OSError(f"could not write image {path}")


def _render_chunk(task) -> tuple[str, int, list[SampleRecord]]:
    """Worker: render samples [start, stop) of a split, write their images, return their records."""
    config, out, split, start, stop = task
    records = []
    for index in range(start, stop):
        image, record, depth = render_sample_depth(config, split, index)
        write_image(Path(out) / record.image_path, image)
        if depth is not None and not cv2.imwrite(str(Path(out) / record.extra["depth_image"]), depth):
            raise OSError(f"could not write depth image {record.extra['depth_image']}")
        records.append(record)
    return split, start, records


def _tasks(config: GenerateConfig, out: Path, chunk: int) -> list[tuple]:
    return [(config, str(out), split, start, min(start + chunk, n))
            for split, n in config.file_counts().items() for start in range(0, n, chunk)]


def _run_tasks(tasks: list[tuple], workers: int, chunk: int, progress: bool) -> list[tuple]:
    total = sum(t[4] - t[3] for t in tasks)
    bar = tqdm(total=total, unit="img", desc="synthetic", disable=not progress)
    results = []
    if workers == 0:  # in this process (debugging, tests)
        for task in tasks:
            results.append(_render_chunk(task))
            bar.update(task[4] - task[3])
    else:
        recycle = max(1, RECYCLE_SAMPLES // chunk)
        with multiprocessing.get_context().Pool(workers, maxtasksperchild=recycle) as pool:
            for result in pool.imap_unordered(_render_chunk, tasks):
                results.append(result)
                bar.update(len(result[2]))
    bar.close()
    return results


def generate_dataset(out, config: GenerateConfig, workers: int = 2, chunk: int = 25, overwrite: bool = False,
                     progress: bool = True) -> dict:
    """Generate (or reuse) the cache at ``out``; returns its manifest.

    A complete cache made with the same config is reused; one made with another config raises ValueError
    unless ``overwrite`` (then it is regenerated); an interrupted one is regenerated.
    """
    out = Path(out)
    if workers < 0 or chunk < 1:
        raise ValueError(f"workers must be >= 0 and chunk >= 1, got {workers}, {chunk}")
    manifest = load_manifest(out)
    if manifest is not None and not overwrite:
        stored, wanted = manifest.get("config", {}), config.to_json()
        if stored != wanted:
            diff = {k: (stored.get(k), wanted.get(k)) for k in sorted(set(stored) | set(wanted))
                    if stored.get(k) != wanted.get(k)}
            raise ValueError(f"{out} holds a cache made with other arguments (stored, requested): {diff}; "
                             "pass --overwrite to regenerate it, or choose another --out")
        if cache_is_complete(out, manifest):
            return manifest
    clear_outputs(out)
    counts = config.file_counts()
    for split in counts:
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    results = _run_tasks(_tasks(config, out, chunk), workers, chunk, progress)
    elapsed = time.perf_counter() - started
    by_split: dict[str, list[SampleRecord]] = {split: [] for split in counts}
    for split, _start, records in sorted(results, key=lambda r: (list(counts).index(r[0]), r[1])):
        by_split[split].extend(records)
    for split, records in by_split.items():
        write_records(str(out / f"{split}.jsonl"), records)
    categories = default_template_categories() + config.extra_categories
    write_templates(out / "templates.json", compute_templates(config.template_instances, config.seed, categories))
    manifest = {"config": config.to_json(), "config_counts": counts,
                "splits": {split: split_summary(records) for split, records in by_split.items()}}
    if config.real_meshes is not None:  # which meshes each file holds
        manifest["real_models"] = {s: [m.id for m in ms] for s, (ms, _) in config.real_blocks().items()}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    total = sum(counts.values())
    if progress and total:
        print(f"generated {total} samples in {elapsed:.1f} s ({total / elapsed:.1f} images/s, "
              f"{workers} workers) into {out}", file=sys.stderr)
    return manifest


def planned_manifest(config: GenerateConfig) -> dict:
    """What ``generate_dataset`` would write to manifest.json for ``config``, without rendering: the config, the
    counts per split (``splits.<split>.samples``) and the real models per file, marked ``"planned": true`` (the
    per-split summary figures need the renders). A training run's record keeps it (``training.model_card``)."""
    counts = config.file_counts()
    manifest = {"config": config.to_json(), "config_counts": counts, "planned": True,
                "splits": {split: {"samples": n} for split, n in counts.items()}}
    if config.real_meshes is not None:
        manifest["real_models"] = {s: [m.id for m in ms] for s, (ms, _) in config.real_blocks().items()}
    return manifest


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="data/synthetic/default", help="cache folder (created if missing)")
    for split, default in (("train", 20000), ("val", 500), ("test", 1000), ("novel", 1000)):
        parser.add_argument(f"--{split}", type=int, default=default, help=f"number of {split} samples")
    parser.add_argument("--size", type=int, default=256, help="image width and height in pixels")
    parser.add_argument("--seed", type=int, default=0, help="random seed; same seed, same bytes")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (0 = in this process)")
    parser.add_argument("--format", dest="image_format", choices=IMAGE_FORMATS, default="png",
                        help="image file format (jpg is written at quality 95)")
    parser.add_argument("--template-instances", type=int, default=DEFAULT_INSTANCES,
                        help="instances per category averaged into templates.json")
    parser.add_argument("--wide-fov-deg", type=float, nargs=2, metavar=("LOW", "HIGH"), default=None,
                        help="wide cameras: horizontal field of view range in degrees (e.g. 40 100), off-centre "
                             "objects, labels in the perspective crop's virtual camera (default: off)")
    parser.add_argument("--wide-offset", type=float, default=WideCameraConfig.offset,
                        help="with --wide-fov-deg: largest shift of the object's centre toward the image edge, "
                             "0 (centred) to 1 (touching the edge)")
    parser.add_argument("--wide-span", type=float, nargs=2, metavar=("LOW", "HIGH"),
                        default=WideCameraConfig.span,
                        help="with --wide-fov-deg: object diameter over the image width, range")
    parser.add_argument("--dense", action="store_true",
                        help="also write each object's uint16 depth map for dense surface targets "
                             "(training.train --dense-targets; default: off)")
    realmesh.add_arguments(parser)
    parser.add_argument("--extra-categories", default="", metavar="NAMES",
                        help=f"comma-separated procedural categories added to the train and val splits and the "
                             f"templates, from {','.join(EXTRA_CATEGORIES)} (default: none; test and novel "
                             f"unchanged)")
    parser.add_argument("--chunk", type=int, default=25, help="samples per worker task")
    parser.add_argument("--overwrite", action="store_true",
                        help="regenerate even if --out holds a cache made with other arguments")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    parser.add_argument("--plan-only", metavar="FILE", default=None,
                        help="render nothing: write the manifest this command would produce (config, counts, real "
                             "models) to FILE, e.g. a training run's data record")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        wide_fov = None if args.wide_fov_deg is None else tuple(args.wide_fov_deg)
        config = GenerateConfig(args.train, args.val, args.test, args.novel, args.size, args.seed,
                                args.image_format, args.template_instances, wide_fov, args.wide_offset,
                                tuple(args.wide_span), args.dense, args.real_meshes, args.real_split,
                                args.real_views, args.real_val_views,
                                None if args.real_sources is None else tuple(args.real_sources.split(",")),
                                tuple(c for c in args.extra_categories.split(",") if c))
        if args.plan_only:
            Path(args.plan_only).write_text(json.dumps(planned_manifest(config), indent=1) + "\n", encoding="utf-8")
            return 0
        manifest = generate_dataset(args.out, config, args.workers, args.chunk, args.overwrite,
                                    progress=not args.quiet)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        counts = {s: v["samples"] for s, v in manifest["splits"].items()}
        print(f"cache {os.path.abspath(args.out)}: {counts}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
