"""Reading MATLAB ``.mat`` annotation files with scipy: the awkward cases in one place.

Files are loaded with ``scipy.io.loadmat(squeeze_me=True, struct_as_record=False)``, so a MATLAB struct
becomes a ``scipy.io.matlab.mat_struct`` with attributes, and a struct array becomes a numpy object array of
them. Squeezing is what makes the release files awkward: a struct array of one element is returned as the
bare struct (not an array), an empty field is an empty array, a 1x1 number is a numpy scalar and a 1x3
vector is a (3,) array. The helpers below turn those into plain Python values.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import scipy.io
from scipy.io.matlab import MatReadError, mat_struct


def load_mat(path: str | Path) -> dict[str, Any]:
    """Load a ``.mat`` file (squeezed, structs as attribute objects); raises ValueError naming the file."""
    try:
        return scipy.io.loadmat(str(path), squeeze_me=True, struct_as_record=False)
    except FileNotFoundError:
        raise
    # scipy raises a variety of errors on truncated or foreign files (IndexError on a short header).
    except (MatReadError, ValueError, TypeError, OSError, IndexError, KeyError, NotImplementedError) as exc:
        raise ValueError(f"{path}: not a readable MATLAB .mat file ({exc})") from exc


def is_struct(value: Any) -> bool:
    return isinstance(value, mat_struct)


def struct_list(value: Any) -> list[mat_struct]:
    """A struct, a struct array (any shape) or an empty value -> a list of structs (possibly empty)."""
    if value is None:
        return []
    if is_struct(value):
        return [value]
    if isinstance(value, np.ndarray):
        return [item for item in value.ravel() if is_struct(item)]
    return []


def field_names(struct: mat_struct) -> tuple[str, ...]:
    """The struct's field names in file order."""
    return tuple(getattr(struct, "_fieldnames", ()) or ())


def get_field(struct: Any, name: str, default: Any = None) -> Any:
    """``struct.name``, or ``default`` when the struct is missing, lacks the field or the field is empty."""
    if not is_struct(struct) or name not in field_names(struct):
        return default
    value = getattr(struct, name)
    return default if is_empty(value) else value


def is_empty(value: Any) -> bool:
    """True for MATLAB ``[]``, ``''`` and empty cell arrays as scipy returns them."""
    if value is None:
        return True
    if isinstance(value, np.ndarray):
        return value.size == 0
    if isinstance(value, str):
        return value == ""
    return False


def as_float(value: Any, default: float | None = None) -> float | None:
    """A numeric scalar (numpy scalar, 0-d or 1-element array) as float; ``default`` if empty or not numeric."""
    if is_empty(value):
        return default
    try:
        arr = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        return default
    if arr.size != 1 or not np.isfinite(arr[0]):
        return default
    return float(arr[0])


def as_int(value: Any, default: int | None = None) -> int | None:
    """A numeric scalar as int (MATLAB stores flags and indices as doubles or uint8)."""
    number = as_float(value, None)
    return default if number is None else int(round(number))


def as_bool(value: Any, default: bool = False) -> bool:
    number = as_float(value, None)
    return default if number is None else bool(number != 0)


def as_text(value: Any, default: str = "") -> str:
    """A MATLAB char array as str; numpy string scalars and 1-element arrays are unwrapped."""
    if is_empty(value):
        return default
    if isinstance(value, np.ndarray):
        if value.size != 1:
            return default
        value = value.ravel()[0]
    return str(value)


def as_vector(value: Any, length: int) -> np.ndarray | None:
    """A numeric vector of exactly ``length`` finite values as float64 (length,), else None (empty/missing)."""
    if is_empty(value) or is_struct(value):
        return None
    try:
        arr = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        return None
    if arr.size != length or not np.all(np.isfinite(arr)):
        return None
    return arr


def as_matrix(value: Any, columns: int, name: str, source: str | Path) -> np.ndarray:
    """A numeric (N, columns) matrix as float64; a single squeezed row comes back as (1, columns).

    Raises ValueError naming ``name`` and ``source`` when the value is missing or has the wrong shape.
    """
    if is_empty(value):
        raise ValueError(f"{source}: field {name!r} is empty; expected an (N, {columns}) matrix")
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1 and arr.size == columns:
        arr = arr.reshape(1, columns)
    if arr.ndim != 2 or arr.shape[1] != columns:
        raise ValueError(f"{source}: field {name!r} has shape {arr.shape}; expected (N, {columns})")
    return arr
