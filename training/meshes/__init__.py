"""Real artist-made meshes from Debian packages, normalised to the canonical frame with category keypoints.

    python -m training.meshes --out data/meshes --sources torcs,redeclipse,morse,flightgear_ai,flightgear_base,crrcsim

Steps (one module each): ``sources`` (which package, licence, archive paths, format), ``fetch`` (apt-get download
and extract only those paths), ``convert`` (assimp to OBJ, scenes split by top-level object, helper objects
dropped), ``objfile`` (a small OBJ reader / writer), ``labels`` (the reviewed table ``models.csv``: category, up /
front axes, symmetry, split), ``normalise`` (canonical frame: z up, front toward -y, centred, largest side 1),
``keypoints`` (per-category anchors in the canonical box snapped onto the surface), ``real_instance`` (a normalised
mesh as a ``training.synthetic.instance.Instance``, so the synthetic scene renderer and visibility work unchanged)
and ``contact_sheet`` (azimuth 0 / 90 / 180 renders to check fronts by eye). Only the packages of
``sources.SOURCES`` are fetched (an allow-list); the ones ../shared/notes/mesh_sources.md reserves for independent
evaluation are not among them.
"""
