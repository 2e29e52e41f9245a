"""The procedural categories: their fixed keypoint name lists, builders, and the seen / novel / extra split.

``CATEGORIES[name].keypoint_names`` is the category's full, fixed list of semantic keypoints (the template's
order); an instance has a subset, depending on its variant (legs, arms, stand, ...). ``build_instance``
rebuilds an instance exactly from its seed. Canonical frame and side names: see ``instance``.

``SEEN_CATEGORIES`` (train / val / test), ``NOVEL_CATEGORIES`` (held out) and ``EXTRA_CATEGORIES`` (opt-in
seen-type categories, ``motorbike`` and ``train``, built only when a cache asks for them) partition
``CATEGORIES``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from training.synthetic import furniture, household, motorbike, railway, vehicles
from training.synthetic.instance import Instance


@dataclass(frozen=True)
class Category:
    """A procedural category: its name, full keypoint name list and builder ``build(seed) -> Instance``."""

    name: str
    keypoint_names: tuple[str, ...]
    build: Callable[[int], Instance]


CATEGORIES: dict[str, Category] = {c.name: c for c in (
    Category("aeroplane", vehicles.PLANE_KEYPOINTS, vehicles.build_aeroplane),
    Category("bicycle", vehicles.BICYCLE_KEYPOINTS, vehicles.build_bicycle),
    Category("boat", vehicles.BOAT_KEYPOINTS, vehicles.build_boat),
    Category("bottle", household.BOTTLE_KEYPOINTS, household.build_bottle),
    Category("bus", vehicles.BUS_KEYPOINTS, vehicles.build_bus),
    Category("car", vehicles.CAR_KEYPOINTS, vehicles.build_car),
    Category("chair", furniture.CHAIR_KEYPOINTS, furniture.build_chair),
    Category("diningtable", furniture.TABLE_KEYPOINTS, furniture.build_diningtable),
    Category("sofa", furniture.SOFA_KEYPOINTS, furniture.build_sofa),
    Category("tvmonitor", household.TV_KEYPOINTS, household.build_tvmonitor),
    Category("bench", furniture.BENCH_KEYPOINTS, furniture.build_bench),
    Category("cabinet", household.CABINET_KEYPOINTS, household.build_cabinet),
    Category("bed", furniture.BED_KEYPOINTS, furniture.build_bed),
    Category("bookshelf", household.BOOKSHELF_KEYPOINTS, household.build_bookshelf),
    Category("motorbike", motorbike.MOTORBIKE_KEYPOINTS, motorbike.build_motorbike),
    Category("train", railway.TRAIN_KEYPOINTS, railway.build_train),
)}

# Held out of train / val / test entirely, for the generalisation experiment on novel categories. Chosen so
# each has a close seen relative (bed ~ sofa / bench, bookshelf ~ cabinet, boat ~ car / bus) and so the
# Pascal3D+ categories all stay seen.
NOVEL_CATEGORIES: tuple[str, ...] = ("bed", "bookshelf", "boat")
# Seen-type categories built only when a cache asks for them (training.synthetic.generate --extra-categories),
# so default caches, their test splits and templates stay as recorded.
EXTRA_CATEGORIES: tuple[str, ...] = ("motorbike", "train")
SEEN_CATEGORIES: tuple[str, ...] = tuple(c for c in CATEGORIES
                                         if c not in NOVEL_CATEGORIES and c not in EXTRA_CATEGORIES)


# The symmetry the runtime assumes per category (ONNX metadata ``starmap.symmetries``, ``training.export``): the
# one that holds for most instances. Bottles are bodies of revolution whose label or handle breaks it when seen;
# tables are rectangular (2-fold) or round on 4 legs (4-fold, which includes the 2-fold turns), except round
# tripods (about 6 % of tables, not folded). Benches without a back rest (40 %) and double-ended trains (30 %)
# are 2-fold but not declared here.
CATEGORY_SYMMETRY: dict[str, str] = {"bottle": "continuous|broken_by=label+handle", "diningtable": "discrete:2"}


def get_category(name: str) -> Category:
    """The category called ``name``; an unknown name raises ValueError listing the known ones."""
    try:
        return CATEGORIES[name]
    except KeyError:
        raise ValueError(f"unknown category {name!r}; known: {', '.join(sorted(CATEGORIES))}") from None


def build_instance(category: str, seed: int) -> Instance:
    """Build (and normalise) the instance of ``category`` with the given seed (an int >= 0)."""
    if int(seed) < 0:
        raise ValueError(f"instance seed must be >= 0, got {seed}")
    return get_category(category).build(int(seed))
