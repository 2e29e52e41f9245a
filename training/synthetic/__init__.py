"""Synthetic multi-category training data with exact keypoints, visibility, depths and viewpoints.

Modules, from geometry up:

- ``shapes``: closed meshes (box, cylinder / frustum, sphere, convex hull) and materials;
- ``instance``: an instance's parts and named keypoints, the canonical normalisation, colours;
- ``furniture``, ``household``, ``vehicles``: the procedural builders; ``categories``: the registry
  (``CATEGORIES``, ``NOVEL_CATEGORIES``, ``build_instance``);
- ``renderer``: pinhole camera and the pybullet TinyRenderer z-buffer; ``textures``: texture pool and
  backgrounds; ``scene``: posed objects, occluders, lights, annotations (``render_scene``,
  ``generate_sample``);
- ``templates``: per-category mean keypoints; ``generate``: the cached dataset and its CLI.
"""
