"""Reader for the ObjectNet3D release producing ``SampleRecord``s.

Layout under the release root::

    Annotations/<id>.mat        record: filename, imgsize (or size), objects (class, bbox, viewpoint,
                                cad_index, truncated, occluded, difficult, optional anchors)
    CAD/mat/<cat>.mat           struct array <cat> of CAD models (vertices, faces, keypoint fields or pnames)
    Images/<filename>
    Image_sets/{train,val,test}.txt   image ids, one per line

The object conventions are Pascal3D+'s (same ``project_3d.m``; see ``annotation.py`` for the awkward cases).
The release has no 2-D keypoint annotations for most objects: those get every CAD keypoint projected, with
visibility from ray casting against the object's own CAD mesh and the image bounds. Splits are the release's
lists, unchanged (``train`` / ``val`` / ``test``); categories are the 100 ``class`` names, read from the files.
Image paths in the records are relative to the release root.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from pathlib import Path

from tqdm import tqdm

from training.records import SampleRecord

from .annotation import build_record, image_size_of, parse_objects
from .cad import CadLibrary
from .mat_utils import as_text, get_field, load_mat
from .pascal3d import PASCAL3D_KEYPOINTS, read_id_list

SOURCE = "objectnet3d"
SPLITS = ("train", "val", "test")


def _split_of_ids(root: Path, splits: Iterable[str]) -> dict[str, str]:
    id_split: dict[str, str] = {}
    for split in splits:
        path = root / "Image_sets" / f"{split}.txt"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: missing ObjectNet3D image set list for split {split!r}")
        for image_id in read_id_list(path):
            id_split.setdefault(image_id, split)
    return id_split


def _build(obj, cads: CadLibrary, path: Path, root: Path, filename: str, image_size, split: str):
    try:
        return build_record(obj, cads.model(obj.category, obj.cad_index), PASCAL3D_KEYPOINTS.get(obj.category, ()),
                            str(Path("Images") / filename), image_size, split, SOURCE,
                            {"annotation": str(path.relative_to(root))})
    except ValueError as exc:
        raise ValueError(f"{path}, object {obj.index + 1}: {exc}") from exc


def read_objectnet3d(root: str | Path, splits: Iterable[str] = SPLITS, categories: Iterable[str] | None = None,
                     skipped: Counter | None = None, progress: bool = False) -> list[SampleRecord]:
    """Records of the ObjectNet3D release at ``root`` for the listed ``splits``, optionally only ``categories``.

    Image ids listed in a split without an annotation file are counted in ``skipped["no_annotation"]`` (the
    release withholds the test annotations); other reasons: other_class (not in ``categories``), bad_box,
    no_cad_index, no_keypoints. Raises FileNotFoundError for a missing list or CAD file.
    """
    root = Path(root)
    splits = tuple(splits)
    bad = [s for s in splits if s not in SPLITS]
    if bad:
        raise ValueError(f"unknown ObjectNet3D splits {bad}; choose from {SPLITS}")
    wanted = None if categories is None else set(categories)
    skipped = Counter() if skipped is None else skipped
    cads = CadLibrary(lambda cat: root / "CAD" / "mat" / f"{cat}.mat")
    records: list[SampleRecord] = []
    for image_id, split in tqdm(sorted(_split_of_ids(root, splits).items()), desc="objectnet3d",
                                disable=not progress):
        path = root / "Annotations" / f"{image_id}.mat"
        if not path.is_file():
            skipped["no_annotation"] += 1
            continue
        record = load_mat(path).get("record")
        if record is None:
            raise ValueError(f"{path}: no 'record' struct; is this an ObjectNet3D annotation file?")
        filename = as_text(get_field(record, "filename"), f"{image_id}.JPEG")
        image_size = image_size_of(record, path)
        for obj in parse_objects(record):
            if wanted is not None and obj.category not in wanted:
                skipped["other_class"] += 1
            elif obj.bbox is None or obj.bbox[2] <= obj.bbox[0] or obj.bbox[3] <= obj.bbox[1]:
                skipped["bad_box"] += 1
            elif obj.cad_index is None:
                skipped["no_cad_index"] += 1
            else:
                built = _build(obj, cads, path, root, filename, image_size, split)
                if built is None:
                    skipped["no_keypoints"] += 1
                else:
                    records.append(built)
    return records
