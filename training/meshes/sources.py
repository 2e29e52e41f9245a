"""The registry packages real meshes come from: apt name, licence, archive paths to extract, format.

Facts verified in ../shared/notes/mesh_sources.md (Debian bookworm main). ``members`` are tar wildcard patterns
(``tar --wildcards``, where ``*`` also matches ``/``, so patterns must not overlap) of the paths inside the
package's data archive; ``exclude`` patterns skip files among them (TORCS level-of-detail copies). ``scene``
marks files holding many objects, split by top-level node.

``SOURCES`` is an allow-list: ``make meshes`` fetches these packages and no others (``--sources`` names its keys),
so the packages ../shared/notes/mesh_sources.md reserves for independent evaluation are never downloaded. Add a
source only from that note's training list.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Source:
    """One package: short name (the models.csv ``source``), apt package, licence, tar patterns, mesh format."""

    name: str
    package: str
    licence: str
    members: tuple[str, ...]
    mesh_format: str
    exclude: tuple[str, ...] = ()
    scene: bool = False


SOURCES: dict[str, Source] = {s.name: s for s in (
    Source("torcs", "torcs-data", "GPL-2+ (some cars Free Art Licence)",
           ("./usr/share/games/torcs/cars/*/*.acc",), "ac3d", exclude=("*-lod*",)),
    Source("redeclipse", "redeclipse-data", "CC0 (nieb models)",
           ("./usr/share/games/redeclipse/data/nieb/*model.obj", "./usr/share/games/redeclipse/data/nieb/*diffuse.png"),
           "obj"),
    Source("morse", "morse-simulator-data", "BSD-3-clause",
           ("./usr/share/morse/data/props/furnitures.blend", "./usr/share/morse/data/props/computer_parts.blend"),
           "blend", scene=True),
    Source("flightgear_ai", "flightgear-data-ai", "GPL-2+",
           ("./usr/share/games/flightgear/AI/Aircraft/*/Models/*.ac",), "ac3d"),
)}


def get_source(name: str) -> Source:
    """The source called ``name``; an unknown name raises ValueError listing the known ones."""
    try:
        return SOURCES[name]
    except KeyError:
        raise ValueError(f"unknown mesh source {name!r}; known: {', '.join(SOURCES)}") from None


def parse_sources(text: str) -> tuple[Source, ...]:
    """Sources from a comma-separated list of names ("torcs,redeclipse")."""
    names = [n.strip() for n in str(text).split(",") if n.strip()]
    if not names:
        raise ValueError("--sources needs at least one name, e.g. torcs,redeclipse,morse")
    return tuple(get_source(n) for n in names)
