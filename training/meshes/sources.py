"""The registry packages real meshes come from: apt name, licence, archive paths to extract, format.

Facts verified in ../shared/notes/mesh_sources.md (Debian bookworm main). ``members`` are tar wildcard patterns
(``tar --wildcards``, where ``*`` also matches ``/``, so patterns must not overlap) of the paths inside the
package's data archive; ``exclude`` patterns skip files among them (TORCS level-of-detail copies). ``scene``
marks files holding many objects, split by top-level node. ``helpers`` are case-insensitive ``fnmatch``
patterns of object (node) names dropped from every model of the source (``convert.convert_single``): FlightGear
draws a blurred disc over a spinning propeller, and a parked aircraft must show its blades only.

``SOURCES`` is an allow-list: ``make meshes`` fetches these packages and no others (``--sources`` names its keys),
so the packages ../shared/notes/mesh_sources.md reserves for independent evaluation are never downloaded. Add a
source only from that note's training list.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Source:
    """One package: short name (the models.csv ``source``), apt package, licence, tar patterns, mesh format,
    and the tar excludes, scene flag and helper-node patterns of the module doc."""

    name: str
    package: str
    licence: str
    members: tuple[str, ...]
    mesh_format: str
    exclude: tuple[str, ...] = ()
    scene: bool = False
    helpers: tuple[str, ...] = ()


# The FlightGear AI aircraft models.csv uses (one file each, under AI/Aircraft/; textures are not needed: the
# renderer uses material colours). Extracting only these keeps raw/ at ~20 MB of the package's 287 MB.
FLIGHTGEAR_AI_MODELS = (
    "717/Models/717.ac", "727/Models/727-200.ac", "738/Models/737-800.ac", "747/Models/744.ac",
    "757/Models/757-200.ac", "777/Models/77W.ac", "787/Models/788.ac", "A320/Models/A320.ac",
    "A332/Models/A332.ac", "A380/Models/388.ac", "MD80/Models/md-80.ac", "tu154b/Model/tu154B.ac",
    "CR2/Models/CR2.ac", "E90/Models/E90.ac", "Fokker-100/Models/fokker100.ac", "BAE146-300/Models/BAE146-300.ac",
    "AT7/Models/AT7.ac", "DH4/Models/DH4.ac", "Saab-2000/Models/Saab-2000.ac", "Citation-Bravo/Models/bravo.ac",
    "c172/Models/c172p.ac", "pa-28/Models/pa-28.ac", "Diamond-Da42/Models/da42.ac",
    "Cessna208Caravan/Models/caravan.ac", "b1900d/Models/b1900d.ac", "F-15/Models/F-15-lowpoly.ac",
    "F-18/Models/F-18-model.ac", "eurofighter/Models/typhoon-ai.ac", "MiG-21bis/Models/MiG-21bis-lowpoly.ac",
    "Spitfire/Models/spitfireIIa.ac",
)
# Spinning-propeller helpers (propblur, Prop_Blur_L, DH4_Blur, left-blur, propdisc, left_propdisk,
# PropellerDisk, Propeller.Fast, LHFastprop); "*blur*" alone would also drop a canopy lining ("Doublure").
PROPELLER_HELPERS = ("*prop*blur*", "*_blur", "*-blur", "*prop*dis[ck]*", "*prop*fast*", "*fastprop*")

# The FlightGear scenery models models.csv uses (under Scenery/Models/): cars, buses and boats, one file (livery)
# per type. Unlike the AI aircraft their forward axis differs per file (models.csv labels each).
FLIGHTGEAR_BASE_MODELS = (
    "Transport/bmw3silver.ac", "Transport/camarored.ac", "Transport/dodgeramblue.ac", "Transport/hatchback_red.ac",
    "Transport/honda1.ac", "Transport/hondacrvred.ac", "Transport/tcamryblue.ac", "Transport/vwgolfsilver.ac",
    "Transport/mazda_wagontaxi.ac", "Transport/gr_policar1.ac", "Transport/pickupred1.ac", "Transport/vanwhite1.ac",
    "Transport/tourbus1.ac", "Transport/bussmallwhite.ac", "Airport/Vehicle/Cobus_3000.ac",
    "Airport/Vehicle/Cobus_2700s.ac", "Airport/Vehicle/lirq_cobus3000.ac", "Maritime/Civilian/Catamaran.ac",
    "Maritime/Civilian/Dhow_40ft.ac", "Maritime/Civilian/Dutch_Master.ac", "Maritime/Civilian/HamburgExpress.ac",
    "Maritime/Civilian/HouseBoat1.ac", "Maritime/Civilian/LargeFerry.ac", "Maritime/Civilian/LargeTrawler.ac",
    "Maritime/Civilian/Pilot_Boat.ac", "Maritime/Civilian/SuperTanker.ac",
    "Maritime/Civilian/Thames_Police_Boat.ac", "Maritime/Civilian/Tyne_Lifeboat.ac",
    "Maritime/Civilian/lake-sailingboat.ac", "Maritime/Civilian/wooden_boat.ac", "Maritime/Misc/Narrowboat.ac",
    "Maritime/Military/LCM6.ac", "Maritime/Military/Carrier_A01.ac", "Maritime/Civilian/FerryBoat1.ac",
    "Maritime/Civilian/SailBoatUnderSail.ac", "Maritime/Civilian/ContainerShip.ac",
    "Maritime/Military/OliverPerryFFG.ac",
)
# Far level-of-detail copies ("LOD 1000.000000/4000.000000" beside "LOD 0.000000/1000.000000") and ships'
# wake planes, which lie on the water far behind the stern.
SCENERY_HELPERS = ("lod [1-9]*", "wake")

# The CRRCSim model aircraft the table uses (objects/<name>.ac): sailplanes, trainers, aerobatic and sport
# planes, a biplane; every file nose +z, +y up, span along x. Left out: the helicopters and quadcopters
# (copter3, copter5, heli, qc01), the tailless flying wings (zagi, zagi-xs, mav, zipper), livery copies of one
# airframe (PilatusB4_26, gap65_raven, qc01_x, wasabi_yr), the flying fields (davis, small, woods_terrain) and
# the scenery props (hut, log, table, trees, ...).
CRRCSIM_MODELS = (
    "Angel_S30E", "Crossfire", "Erwin", "Fireworks_C", "PilatusB4", "Skorpion", "allegro", "apogee", "biplane2",
    "flexifly_xlm", "gap65", "k2", "melyan_01", "outrage", "quickie01", "sovereign", "sport", "supra", "wasabi_wr",
)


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
           tuple(f"./usr/share/games/flightgear/AI/Aircraft/{m}" for m in FLIGHTGEAR_AI_MODELS), "ac3d",
           helpers=PROPELLER_HELPERS),
    Source("flightgear_base", "flightgear-data-base", "GPL-2+",
           tuple(f"./usr/share/games/flightgear/Scenery/Models/{m}" for m in FLIGHTGEAR_BASE_MODELS), "ac3d",
           helpers=SCENERY_HELPERS),
    Source("crrcsim", "crrcsim-data", "GPL-2",
           tuple(f"./usr/share/games/crrcsim/objects/{m}.ac" for m in CRRCSIM_MODELS), "ac3d"),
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
        raise ValueError("--sources needs at least one name, e.g. torcs,redeclipse,morse,flightgear_ai")
    return tuple(get_source(n) for n in names)
