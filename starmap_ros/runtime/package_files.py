"""Where the package's files are: the shipped model, config/*.yaml and the Fast DDS profile.

Packaged files (the shipped model, config/*.yaml, the Fast DDS profile) are looked up in this order:
next to the module (``starmap_ros/models/...``: a source checkout or a pip install with package data), the
source tree's top level (``config/...`` in a checkout), then ``share/starmap_ros`` found through the ament
index (a colcon workspace that has been sourced). ``AMENT_PREFIX_PATH`` is unset outside a workspace, so the
ament index is only the last resort.
"""

from __future__ import annotations

from pathlib import Path

PACKAGE_NAME = "starmap_ros"
DEFAULT_MODEL = "models/starmap_default.onnx"
DEFAULT_CONFIG = "config/starmap.yaml"
FASTDDS_PROFILE = "config/fastdds_profile.xml"
# this module lives in starmap_ros/runtime/; packaged files are relative to starmap_ros/
_PACKAGE_DIR = Path(__file__).resolve().parent.parent


def share_directory() -> Path | None:
    """``share/starmap_ros`` of a sourced workspace via the ament index, or None when not found."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        return None
    try:
        return Path(get_package_share_directory(PACKAGE_NAME))
    except (PackageNotFoundError, LookupError, OSError, ValueError):
        return None


def candidate_paths(relative: str) -> list[Path]:
    """Where ``relative`` (e.g. "models/x.onnx", "config/starmap.yaml") may lie, in lookup order."""
    candidates = [_PACKAGE_DIR / relative, _PACKAGE_DIR.parent / relative]
    share = share_directory()
    if share is not None:
        candidates.append(share / relative)
    return candidates


def find_package_file(relative: str) -> Path | None:
    """The first existing file of ``candidate_paths(relative)``, or None."""
    return next((p for p in candidate_paths(relative) if p.is_file()), None)


def resolve_model_path(model_path: str) -> Path:
    """The model file for the ``model_path`` parameter: empty means the shipped model (see the module doc);
    a relative path is taken from the working directory first, then as a package file. Raises
    FileNotFoundError naming the parameter and every place looked at, or saying that the path is not a
    regular file (a directory, a device) or holds a NUL byte (one error type, so callers handle one)."""
    if model_path:
        if "\x00" in str(model_path):
            raise FileNotFoundError(f"model_path {model_path!r} contains a NUL byte: set it to an exported "
                                    f"StarMap .onnx file")
        path = Path(model_path).expanduser()
        if path.is_file():
            return path
        if path.exists():
            kind = "a directory" if path.is_dir() else "not a regular file"
            raise FileNotFoundError(f"model_path '{model_path}' is {kind}: set it to an exported StarMap "
                                    f".onnx file")
        packaged = None if path.is_absolute() else find_package_file(str(path))
        if packaged is not None:
            return packaged
        raise FileNotFoundError(f"model_path '{model_path}' does not exist (set the model_path parameter "
                                f"to an exported StarMap .onnx file)")
    found = find_package_file(DEFAULT_MODEL)
    if found is None:
        looked = ", ".join(str(p) for p in candidate_paths(DEFAULT_MODEL))
        raise FileNotFoundError(f"the shipped model {DEFAULT_MODEL} was not found (looked in: {looked}); "
                                f"set the model_path parameter to an exported StarMap .onnx file")
    return found


def fastdds_profile_path() -> Path:
    """The package's Fast DDS XML profile (16 MiB shared memory + 4 MiB UDP buffers)."""
    found = find_package_file(FASTDDS_PROFILE)
    if found is None:
        raise FileNotFoundError(f"{FASTDDS_PROFILE} not found in {candidate_paths(FASTDDS_PROFILE)}")
    return found
