"""Real meshes (``make meshes``: ``data/meshes/models.jsonl`` + ``obj/``) as samples of the synthetic generator.

Each real model is drawn with the generator's own randomisation (``scene.generate_instance_frame``: pose, camera,
light, background, occluders, blur and noise) and random materials: with probability ``KEEP_COLOUR_PROB`` the
file's own colours, else one random material (colour and pool texture, as procedural parts get) per material of
the file. Keypoints are the table's snapped ones (``training.meshes.keypoints``; names shared with the procedural
category, so the procedural ``templates.json`` assigns their ids).

Which models go where (whole meshes, never views, split by the table's ``split``; ``--real-split``):

- "test": ``realmesh.jsonl`` (records' split "test") holds the table's test meshes of seen categories;
  ``realmesh_novel.jsonl`` (split "novel") every mesh of a novel category, whatever its table split, since
  novel categories are never trained on.
- "train": the table's train meshes of seen categories go into ``train.jsonl`` and ``val.jsonl`` after the
  procedural samples (novel-category meshes are left out: they would leak the held-out categories).

Every view has its own random generator seeded by (seed, output split, CRC-32 of the model id, view index), so a
model's views do not depend on the other rows of the table. Records carry ``extra["model_id"]``,
``extra["mesh_source"]`` (the registry source) and ``extra["mesh_split"]`` besides the category, ``symmetry``
and ``view_symmetry`` every generated record has.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from starmap_ros.core.symmetry import Symmetry
from training.meshes.objfile import read_obj
from training.meshes.real_instance import KEYPOINT_SLACK, material_parts, model_seed
from training.records import SampleRecord
from training.synthetic.categories import CATEGORIES, NOVEL_CATEGORIES, SEEN_CATEGORIES
from training.synthetic.instance import Instance, random_material
from training.synthetic.renderer import Frame
from training.synthetic.scene import SampleConfig, generate_instance_frame

REAL_SPLIT_CHOICES = ("test", "train")
REAL_TEST_FILES = {"realmesh": "test", "realmesh_novel": "novel"}  # output split -> records' split
STREAM = 0x5EA1  # seed-sequence tag that keeps real-mesh views apart from the procedural samples
OUTPUT_SPLITS = ("train", "val", "test", "novel", "realmesh", "realmesh_novel")  # positions in the seed
KEEP_COLOUR_PROB = 0.3
TEXTURED_PROB = 0.6


@dataclass(frozen=True)
class RealModel:
    """One built model of ``models.jsonl``: id, registry source, category, table split (train / test), symmetry
    (text form), canonical OBJ path, keypoint names (K,) and canonical points ((x, y, z), ...) (K,)."""

    id: str
    source: str
    category: str
    split: str
    symmetry: str
    obj: str
    names: tuple[str, ...]
    points: tuple[tuple[float, float, float], ...]


def parse_model(entry: dict, mesh_dir: Path) -> RealModel:
    """A RealModel from one models.jsonl entry; the OBJ is looked up under ``mesh_dir/obj`` by its file name."""
    where = f"{mesh_dir / 'models.jsonl'} model {entry.get('id')!r}"
    if entry.get("category") not in CATEGORIES:
        raise ValueError(f"{where}: category {entry.get('category')!r} unknown; rebuild with make meshes")
    names, points = tuple(entry["keypoint_names"]), tuple(tuple(map(float, p)) for p in entry["keypoints"])
    unknown = sorted(set(names) - set(CATEGORIES[entry["category"]].keypoint_names))
    if unknown or len(names) != len(points) or not names:
        raise ValueError(f"{where}: keypoints {names} do not fit the category list (unknown {unknown})")
    Symmetry.from_text(entry["symmetry"])  # a clear error for a bad symmetry now, not in a worker
    obj = mesh_dir / "obj" / Path(entry["obj"]).name
    if not obj.is_file():
        raise ValueError(f"{where}: mesh {obj} is missing; run make meshes")
    return RealModel(entry["id"], entry["source"], entry["category"], entry["split"], entry["symmetry"], str(obj),
                     names, points)


@lru_cache(maxsize=8)
def read_model_table(mesh_dir: str) -> tuple[RealModel, ...]:
    """All models of ``mesh_dir/models.jsonl``, sorted by id; ValueError naming the fix when it is missing."""
    root = Path(mesh_dir)
    path = root / "models.jsonl"
    if not path.is_file():
        raise ValueError(f"--real-meshes {mesh_dir}: no {path}; run make meshes (or pass the folder it wrote)")
    entries = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    return tuple(sorted((parse_model(e, root) for e in entries), key=lambda m: m.id))


def split_models(models: tuple[RealModel, ...], real_split: str) -> dict[str, tuple[RealModel, ...]]:
    """Output split -> its models, for ``--real-split`` "test" or "train" (module doc)."""
    if real_split == "test":
        return {"realmesh": tuple(m for m in models if m.split == "test" and m.category in SEEN_CATEGORIES),
                "realmesh_novel": tuple(m for m in models if m.category in NOVEL_CATEGORIES)}
    if real_split == "train":
        train = tuple(m for m in models if m.split == "train" and m.category in SEEN_CATEGORIES)
        return {"train": train, "val": train}
    raise ValueError(f"--real-split must be one of {REAL_SPLIT_CHOICES}, got {real_split!r}")


def blocks_digest(blocks: dict[str, tuple[tuple[RealModel, ...], int]]) -> str:
    """SHA-1 (hex, 12 digits) of the blocks' models (table fields): a cache from another table is not reused."""
    rows = [[s, m.id, m.category, m.split, m.symmetry, m.names, m.points] for s, (ms, _) in blocks.items() for m in ms]
    return hashlib.sha1(json.dumps(rows).encode()).hexdigest()[:12]


@lru_cache(maxsize=16)
def load_real_instance(model: RealModel) -> Instance:
    """The model's Instance: one part per file material, the table's keypoints, slack ``KEYPOINT_SLACK``."""
    parts = material_parts(read_obj(model.obj))
    points = np.asarray(model.points, dtype=np.float64)
    return Instance(model.category, model_seed(model.id), parts, model.names, points,
                    np.full(len(model.names), KEYPOINT_SLACK), Symmetry.from_text(model.symmetry), ())


def restyle(instance: Instance, rng: np.random.Generator) -> Instance:
    """The instance with its file colours (probability ``KEEP_COLOUR_PROB``) or a random material per material."""
    if rng.random() < KEEP_COLOUR_PROB:
        return instance
    originals = list(dict.fromkeys(p.material for p in instance.parts))
    new = {m: random_material(rng, "any", TEXTURED_PROB) for m in originals}
    return replace(instance, parts=tuple(replace(p, material=new[p.material]) for p in instance.parts))


def view_rng(seed: int, split: str, model_id: str, view: int) -> np.random.Generator:
    """The random generator of view ``view`` of a model in output split ``split`` (module doc)."""
    return np.random.default_rng(np.random.SeedSequence([seed, STREAM, OUTPUT_SPLITS.index(split),
                                                         model_seed(model_id), view]))


def real_sample_frame(model: RealModel, split: str, view: int, seed: int, size: int,
                      config: SampleConfig | None = None) -> tuple[np.ndarray, SampleRecord, Frame]:
    """View ``view`` of ``model`` in output split ``split``: RGB (size, size, 3) uint8, its record (image_path
    empty; split: the output split's records' split) and the Frame."""
    base = load_real_instance(model)
    image, record, frame = generate_instance_frame(lambda r: restyle(base, r), view_rng(seed, split, model.id, view),
                                                   size, config)
    extra = {**record.extra, "model_id": model.id, "mesh_source": model.source, "mesh_split": model.split}
    return image, replace(record, split=REAL_TEST_FILES.get(split, split), extra=extra), frame


def real_blocks(mesh_dir: str | None, real_split: str, views: int, val_views: int,
                sources: tuple[str, ...] | None = None) -> dict[str, tuple[tuple[RealModel, ...], int]]:
    """Output split -> (its models, views per model) of the generator's real-mesh options; {} when
    ``mesh_dir`` is None. ``views`` for every split but val, which gets ``val_views`` (0: none). ``sources``
    keeps only the models of those registry sources (None: all), so a cache rendered before a source was added
    to the table can be reproduced."""
    if real_split not in REAL_SPLIT_CHOICES:
        raise ValueError(f"--real-split must be one of {REAL_SPLIT_CHOICES}, got {real_split!r}")
    if mesh_dir is None:
        return {}
    if views < 1 or val_views < 0:
        raise ValueError(f"--real-views must be >= 1 and --real-val-views >= 0, got {views}, {val_views}")
    models = read_model_table(str(mesh_dir))
    if sources is not None:
        unknown = sorted(set(sources) - {m.source for m in models})
        if unknown:
            raise ValueError(f"--real-sources {','.join(sources)}: {unknown} have no model in "
                             f"{mesh_dir}/models.jsonl; run make meshes with those sources")
        models = tuple(m for m in models if m.source in sources)
    blocks = split_models(models, real_split)
    return {split: (models, val_views if split == "val" else views) for split, models in blocks.items()}


def block_view(blocks: dict[str, tuple[tuple[RealModel, ...], int]], split: str, index: int, seed: int, size: int,
               config: SampleConfig | None = None) -> tuple[np.ndarray, SampleRecord, Frame]:
    """The ``index``-th real view of output split ``split`` (model ``index // views``, view ``index % views``)."""
    models, views = blocks[split]
    return real_sample_frame(models[index // views], split, index % views, seed, size, config)


def add_arguments(parser) -> None:
    """The generator's real-mesh flags (``GenerateConfig.real_*``) on an argparse parser."""
    parser.add_argument("--real-meshes", default=None, metavar="DIR",
                        help="also render the real meshes of DIR (make meshes: models.jsonl, obj/); default: off")
    parser.add_argument("--real-split", choices=REAL_SPLIT_CHOICES, default="test",
                        help="with --real-meshes: test = held-out meshes into realmesh.jsonl (and novel-category "
                             "meshes into realmesh_novel.jsonl); train = train meshes appended to train/val")
    parser.add_argument("--real-views", type=int, default=10, help="with --real-meshes: random views per mesh")
    parser.add_argument("--real-val-views", type=int, default=1,
                        help="with --real-split train: views per train mesh in val.jsonl (0: none)")
    parser.add_argument("--real-sources", default=None, metavar="A,B",
                        help="with --real-meshes: only the models of these sources (models.csv 'source' column, "
                             "comma-separated; default: all)")
