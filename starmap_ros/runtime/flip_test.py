"""Flip test: the model's output averaged with that of the horizontally mirrored crop.

Test-time augmentation as in the paper's evaluation code: each crop is also run mirrored left-right, the mirrored
output is mirrored back on the output grid, and the two are averaged. A mirrored object is the original with its
canonical x negated (the canonical frame's left-right plane is x = 0: front toward -y, z up), so the mirrored
output's canview x channel is negated before averaging; starmap, canview y / z and depth keep their sign. It costs
a second inference per crop (about 2x the model time) and is off by default (node parameter ``flip_test``).
"""

from __future__ import annotations

import numpy as np

from starmap_ros.runtime.model_spec import ModelSpec

CANVIEW_X_CHANNEL = 1  # output channels: 0 starmap, 1-3 canview x y z (canonical units), 4 depth


def mirror_output(outputs: np.ndarray) -> np.ndarray:
    """The outputs (N, 5, G, G) of mirrored crops mapped back to the unmirrored crops' frame: the grid flipped
    left-right and canview x negated. A new array; ``outputs`` is not changed."""
    back = np.ascontiguousarray(outputs[..., ::-1])
    back[:, CANVIEW_X_CHANNEL] *= -1.0
    return back


class FlipTestRunner:
    """A model runner (``runtime.pipeline.ModelRunner``) whose ``run`` is the mean of the crop's and the mirrored
    crop's outputs. Every other attribute (``spec``, ``input_size``, ``path``, ...) is the wrapped runner's, so the
    node and ``starmap-bag run`` use it in place of their ``StarMapSession``."""

    def __init__(self, runner):
        self.runner = runner
        self.spec: ModelSpec = runner.spec

    def __getattr__(self, name):
        # only reached for attributes not set in __init__: the session's input_size, path, timing, ...
        return getattr(self.runner, name)

    def run(self, batch: np.ndarray) -> np.ndarray:
        """Outputs (N, 5, G, G), float32, of normalised crops (N, 3, S, S); two model calls of N crops each."""
        x = np.asarray(batch)
        outputs = np.asarray(self.runner.run(x))
        mirrored = np.asarray(self.runner.run(np.ascontiguousarray(x[..., ::-1])))
        return (0.5 * (outputs + mirror_output(mirrored))).astype(np.float32, copy=False)


def with_flip_test(runner, enabled: bool):
    """``runner`` itself, or wrapped in a ``FlipTestRunner`` when ``enabled``."""
    return FlipTestRunner(runner) if enabled else runner
