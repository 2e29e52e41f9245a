"""Reader for the official Pascal3D+ release (1.1 layout) producing ``SampleRecord``s.

Layout under the release root::

    Annotations/<cat>_{pascal,imagenet}/<id>.mat    record: filename, size, objects (see annotation.py)
    CAD/<cat>.mat                                    struct array <cat>: vertices, faces, keypoint fields
    Images/<cat>_{pascal,imagenet}/<filename>
    Image_sets/<cat>_imagenet_{train,val}.txt        ImageNet image ids, one per line
    PASCAL/VOCdevkit/VOC2012/ImageSets/Main/<cat>_{train,val}.txt   "<id> <label>" lines

StarMap splits (Zhou et al. 2018, following Tulsiani & Malik): ``train`` = ImageNet train + ImageNet val +
VOC train; ``test`` = the VOC val objects that are not truncated, not occluded and not difficult (the other
VOC val objects are left out). ``imagenet_val_split="val"`` keeps ImageNet val apart as a ``val`` split
instead. Only objects whose ``class`` is the folder's category are read, so a VOC image annotated under two
categories yields each object once. Image paths in the records are relative to the release root.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path

from tqdm import tqdm

from training.records import SampleRecord

from .annotation import build_record, image_size_of, parse_objects
from .cad import CadLibrary
from .mat_utils import as_text, get_field, load_mat

SOURCE = "pascal3d"

# The 12 categories and their keypoint (anchor) names as in the release's annotations, 124 in all.
PASCAL3D_KEYPOINTS: dict[str, tuple[str, ...]] = {
    "aeroplane": ("left_elevator", "left_wing", "noselanding", "right_elevator", "right_wing",
                  "rudder_lower", "rudder_upper", "tail"),
    "bicycle": ("head_center", "left_back_wheel", "left_front_wheel", "left_handle", "left_pedal_center",
                "right_back_wheel", "right_front_wheel", "right_handle", "right_pedal_center", "seat_back",
                "seat_front"),
    "boat": ("head", "head_down", "head_left", "head_right", "tail_left", "tail_right", "tail"),
    "bottle": ("mouth", "body", "body_left", "body_right", "bottom", "bottom_left", "bottom_right"),
    "bus": ("body_back_left_lower", "body_back_left_upper", "body_back_right_lower", "body_back_right_upper",
            "body_front_left_upper", "body_front_right_upper", "body_front_left_lower",
            "body_front_right_lower", "left_back_wheel", "left_front_wheel", "right_back_wheel",
            "right_front_wheel"),
    "car": ("left_front_wheel", "left_back_wheel", "right_front_wheel", "right_back_wheel",
            "upper_left_windshield", "upper_right_windshield", "upper_left_rearwindow",
            "upper_right_rearwindow", "left_front_light", "right_front_light", "left_back_trunk",
            "right_back_trunk"),
    "chair": ("back_upper_left", "back_upper_right", "seat_upper_left", "seat_upper_right", "seat_lower_left",
              "seat_lower_right", "leg_upper_left", "leg_upper_right", "leg_lower_left", "leg_lower_right"),
    "diningtable": ("leg_upper_left", "leg_upper_right", "leg_lower_left", "leg_lower_right",
                    "top_upper_left", "top_upper_right", "top_lower_left", "top_lower_right", "top_up",
                    "top_down", "top_left", "top_right"),
    "motorbike": ("back_seat", "front_seat", "head_center", "headlight_center", "left_back_wheel",
                  "left_front_wheel", "left_handle_center", "right_back_wheel", "right_front_wheel",
                  "right_handle_center"),
    "sofa": ("front_bottom_left", "front_bottom_right", "seat_bottom_left", "seat_bottom_right",
             "left_bottom_back", "right_bottom_back", "top_left_corner", "top_right_corner", "seat_top_left",
             "seat_top_right"),
    "train": ("head_left_bottom", "head_left_top", "head_right_bottom", "head_right_top", "head_top",
              "mid1_left_bottom", "mid1_left_top", "mid1_right_bottom", "mid1_right_top", "mid2_left_bottom",
              "mid2_left_top", "mid2_right_bottom", "mid2_right_top", "tail_left_bottom", "tail_left_top",
              "tail_right_bottom", "tail_right_top"),
    "tvmonitor": ("front_bottom_left", "front_bottom_right", "front_top_left", "front_top_right",
                  "back_bottom_left", "back_bottom_right", "back_top_left", "back_top_right"),
}
PASCAL3D_CATEGORIES: tuple[str, ...] = tuple(PASCAL3D_KEYPOINTS)
SUBSETS = ("imagenet", "pascal")
VOC_SETS = Path("PASCAL/VOCdevkit/VOC2012/ImageSets/Main")


def read_id_list(path: Path) -> list[str]:
    """Image ids of a list file: the first token of each non-empty line (VOC lines carry a label after it)."""
    with open(path, encoding="utf-8") as f:
        return [line.split()[0] for line in f if line.strip()]


def _list_or_none(path: Path) -> set[str] | None:
    return set(read_id_list(path)) if path.is_file() else None


class SplitLists:
    """Which list each image id of a category is in: ImageNet train/val and VOC train/val."""

    def __init__(self, root: Path, category: str) -> None:
        sets = root / "Image_sets"
        voc = root / VOC_SETS
        self.lists = {
            ("imagenet", "train"): _list_or_none(sets / f"{category}_imagenet_train.txt"),
            ("imagenet", "val"): _list_or_none(sets / f"{category}_imagenet_val.txt"),
            ("pascal", "train"): _list_or_none(voc / f"{category}_train.txt") or _list_or_none(voc / "train.txt"),
            ("pascal", "val"): _list_or_none(voc / f"{category}_val.txt") or _list_or_none(voc / "val.txt"),
        }
        missing = [f"{s}_{p}" for (s, p), ids in self.lists.items() if ids is None]
        if len(missing) == len(self.lists):
            raise FileNotFoundError(f"{root}: no image set lists for {category!r} (expected "
                                    f"Image_sets/{category}_imagenet_train.txt and {VOC_SETS}/{category}_train.txt)")

    def which(self, subset: str, image_id: str) -> str | None:
        """"train" / "val" for the list holding the id, None when it is in neither."""
        for part in ("train", "val"):
            ids = self.lists[(subset, part)]
            if ids is not None and image_id in ids:
                return part
        return None


def starmap_split(subset: str, part: str, truncated: bool, occluded: bool, difficult: bool,
                  imagenet_val_split: str = "train") -> str | None:
    """The StarMap split of an object from its subset ("imagenet"/"pascal") and list ("train"/"val").

    None means the object is in no split (a truncated, occluded or difficult VOC val object).
    """
    if subset == "imagenet":
        return "train" if part == "train" else imagenet_val_split
    if part == "train":
        return "train"
    return None if (truncated or occluded or difficult) else "test"


def _annotation_files(root: Path, category: str, subset: str) -> list[Path]:
    folder = root / "Annotations" / f"{category}_{subset}"
    return sorted(folder.glob("*.mat")) if folder.is_dir() else []


def _records_of_file(path: Path, root: Path, category: str, subset: str, part: str, cads: CadLibrary,
                     imagenet_val_split: str, skipped: Counter) -> Iterator[SampleRecord]:
    record = load_mat(path).get("record")
    if record is None:
        raise ValueError(f"{path}: no 'record' struct; is this a Pascal3D+ annotation file?")
    filename = as_text(get_field(record, "filename"))
    if not filename:
        raise ValueError(f"{path}: record.filename is empty")
    image_path = str(Path("Images") / f"{category}_{subset}" / filename)
    image_size = image_size_of(record, path)
    for obj in parse_objects(record):
        if obj.category != category:
            skipped["other_class"] += 1
            continue
        split = starmap_split(subset, part, obj.truncated, obj.occluded, obj.difficult, imagenet_val_split)
        if split is None:
            skipped["voc_val_hard"] += 1
            continue
        if obj.bbox is None or obj.bbox[2] <= obj.bbox[0] or obj.bbox[3] <= obj.bbox[1]:
            skipped["bad_box"] += 1
            continue
        if obj.cad_index is None:
            skipped["no_cad_index"] += 1
            continue
        extra = {"annotation": str(path.relative_to(root)), "subset": subset, "list": part}
        try:
            built = build_record(obj, cads.model(category, obj.cad_index), PASCAL3D_KEYPOINTS.get(category, ()),
                                 image_path, image_size, split, SOURCE, extra)
        except ValueError as exc:
            raise ValueError(f"{path}, object {obj.index + 1}: {exc}") from exc
        if built is None:
            skipped["no_keypoints"] += 1
            continue
        yield built


def read_pascal3d(root: str | Path, categories: Iterable[str] = PASCAL3D_CATEGORIES,
                  splits: Iterable[str] | None = None, imagenet_val_split: str = "train",
                  skipped: Counter | None = None, progress: bool = False) -> list[SampleRecord]:
    """All records of the release at ``root`` for ``categories``, optionally only those in ``splits``.

    ``skipped`` (a Counter) receives the number of objects left out per reason: other_class, voc_val_hard,
    bad_box, no_cad_index, no_keypoints, not_in_image_sets (files whose id is in no list). Raises
    FileNotFoundError when a category has no annotations or lists, ValueError for malformed files.
    """
    root = Path(root)
    if imagenet_val_split not in ("train", "val"):
        raise ValueError(f"imagenet_val_split must be 'train' or 'val', got {imagenet_val_split!r}")
    unknown = [c for c in categories if c not in PASCAL3D_KEYPOINTS]
    if unknown:
        raise ValueError(f"unknown Pascal3D+ categories {unknown}; choose from {PASCAL3D_CATEGORIES}")
    wanted = None if splits is None else set(splits)
    skipped = Counter() if skipped is None else skipped
    cads = CadLibrary(lambda cat: root / "CAD" / f"{cat}.mat")
    records: list[SampleRecord] = []
    for category in categories:
        lists = SplitLists(root, category)
        files = [(s, p) for s in SUBSETS for p in _annotation_files(root, category, s)]
        if not files:
            raise FileNotFoundError(f"{root / 'Annotations'}: no {category}_pascal or {category}_imagenet "
                                    "annotation files; is root the Pascal3D+ release folder?")
        for subset, path in tqdm(files, desc=f"pascal3d {category}", disable=not progress):
            part = lists.which(subset, path.stem)
            if part is None:
                skipped["not_in_image_sets"] += 1
                continue
            for rec in _records_of_file(path, root, category, subset, part, cads, imagenet_val_split, skipped):
                if wanted is None or rec.split in wanted:
                    records.append(rec)
    return records
