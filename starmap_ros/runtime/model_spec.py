"""The model's interface, shared by training (export) and the runtime (ONNX Runtime session).

The network takes a float32 batch (N, 3, S, S) of RGB crops normalised as (pixel / 255 - mean) / std and
returns (N, 5, G, G), G = S / 4, channels ``CHANNELS``. The ONNX file carries a ``ModelSpec`` in its metadata
(``metadata_props``) under the ``starmap.*`` keys so that a model file is self-describing: input and output
size, normalisation, channel layout, the training config and the category templates used for keypoint ids.
Normalisation constants live here and nowhere else.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from starmap_ros.core.keypoint_ids import templates_from_json

INPUT_NAME = "image"
OUTPUT_NAME = "starmap"
CHANNELS = ("starmap", "canview_x", "canview_y", "canview_z", "depth")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
METADATA_PREFIX = "starmap."
FORMAT_VERSION = "1"


@dataclass(frozen=True)
class ModelSpec:
    """What a model file promises: sizes in pixels (input crop S, output grid G), RGB mean/std on a 0-1 scale."""

    input_size: int
    output_size: int
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    channels: tuple[str, ...] = CHANNELS
    config_json: str = "{}"
    templates_json: str = '{"categories": {}}'
    symmetries_json: str = "{}"  # category -> core.symmetry text form ("discrete:2", ...); written when not empty

    def __post_init__(self) -> None:
        if self.input_size <= 0 or self.output_size <= 0 or self.input_size % self.output_size:
            raise ValueError(f"model spec: input size {self.input_size} must be a positive multiple of output "
                             f"size {self.output_size}")
        if tuple(self.channels) != CHANNELS:
            raise ValueError(f"model spec: channels {tuple(self.channels)} differ from the decoder's {CHANNELS}")
        if len(self.mean) != 3 or len(self.std) != 3 or min(self.std) <= 0:
            raise ValueError(f"model spec: mean/std must be 3 values with std > 0, got {self.mean}/{self.std}")

    @classmethod
    def for_model(
        cls,
        input_size: int,
        output_size: int,
        config: Mapping[str, Any] | None = None,
        templates: Mapping[str, Any] | None = None,
    ) -> ModelSpec:
        """The spec of a network with crop side ``input_size`` and grid side ``output_size`` (pixels), the
        default normalisation and channels; the one place that serialises a spec's JSON parts.

        ``config``: JSON-able facts about the model (training config, progress, metrics...), written as compact
        JSON; values JSON cannot hold are written as their ``str()``. ``templates``: the templates JSON object
        (``keypoint_ids.templates_from_json`` format), checked here so that a bad one fails now rather than
        when the model is loaded; None means no categories.
        """
        templates = {"categories": {}} if templates is None else dict(templates)
        templates_from_json(templates)  # raises ValueError naming the malformed part
        return cls(
            input_size=int(input_size),
            output_size=int(output_size),
            config_json=json.dumps(dict(config or {}), separators=(",", ":"), default=str),
            templates_json=json.dumps(templates, separators=(",", ":")),
        )

    def to_metadata(self) -> dict[str, str]:
        """ONNX metadata_props entries (all strings)."""
        p = METADATA_PREFIX
        return {
            p + "format_version": FORMAT_VERSION,
            p + "input_size": str(self.input_size),
            p + "output_size": str(self.output_size),
            p + "mean": json.dumps(list(self.mean)),
            p + "std": json.dumps(list(self.std)),
            p + "channels": json.dumps(list(self.channels)),
            p + "input_name": INPUT_NAME,
            p + "output_name": OUTPUT_NAME,
            p + "config": self.config_json,
            p + "templates": self.templates_json,
            **({p + "symmetries": self.symmetries_json} if self.symmetries_json != "{}" else {}),
        }

    @classmethod
    def from_metadata(cls, metadata: dict[str, str]) -> ModelSpec:
        """Parse metadata written by ``to_metadata``; raises ValueError naming the missing or bad key."""
        p = METADATA_PREFIX
        required = ("input_size", "output_size", "mean", "std", "channels")
        missing = [p + k for k in required if p + k not in metadata]
        if missing:
            raise ValueError(f"model metadata lacks {missing}: export the model with `python -m training.export`")
        try:
            return cls(
                input_size=int(metadata[p + "input_size"]),
                output_size=int(metadata[p + "output_size"]),
                mean=tuple(float(v) for v in json.loads(metadata[p + "mean"])),
                std=tuple(float(v) for v in json.loads(metadata[p + "std"])),
                channels=tuple(json.loads(metadata[p + "channels"])),
                config_json=metadata.get(p + "config", "{}"),
                templates_json=metadata.get(p + "templates", '{"categories": {}}'),
                symmetries_json=metadata.get(p + "symmetries", "{}"),
            )
        except (TypeError, json.JSONDecodeError) as exc:
            raise ValueError(f"model metadata is malformed ({exc})") from exc

    def config(self) -> dict:
        return json.loads(self.config_json)

    def symmetries(self) -> dict[str, str]:
        """Category -> symmetry text form (``starmap_ros.core.symmetry``); empty for models exported without."""
        return dict(json.loads(self.symmetries_json))

    def templates(self) -> dict:
        """The templates JSON object (see ``keypoint_ids.templates_from_json``)."""
        return json.loads(self.templates_json)

    def normalize(self, crops: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """uint8 RGB crops (N, S, S, 3) -> float32 network input (N, 3, S, S)."""
        c = np.asarray(crops)
        if c.ndim == 3:
            c = c[None]
        if c.ndim != 4 or c.shape[3] != 3:
            raise ValueError(f"normalize: crops must be (N, S, S, 3) RGB, got shape {c.shape}")
        return normalize_rgb(c, self.mean, self.std, out)


def normalize_rgb(crops: np.ndarray, mean, std, out: np.ndarray | None = None) -> np.ndarray:
    """(N, S, S, 3) uint8 -> (N, 3, S, S) float32 with (x / 255 - mean) / std per channel."""
    scale = (1.0 / (255.0 * np.asarray(std, dtype=np.float32))).reshape(1, 3, 1, 1)
    shift = (np.asarray(mean, dtype=np.float32) / np.asarray(std, dtype=np.float32)).reshape(1, 3, 1, 1)
    if out is None:
        out = np.empty((crops.shape[0], 3, crops.shape[1], crops.shape[2]), dtype=np.float32)
    np.copyto(out, crops.transpose(0, 3, 1, 2), casting="unsafe")
    out *= scale
    out -= shift
    return out
