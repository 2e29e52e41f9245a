"""The runtime core imports and runs in a process where importing torch is impossible."""

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent("""
    import sys

    class BlockTorch:
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ImportError("torch is blocked in this test")
            return None

    sys.meta_path.insert(0, BlockTorch())
    import numpy as np
    import starmap_ros.core.crop, starmap_ros.core.decode, starmap_ros.core.geometry, starmap_ros.core.keypoint_ids
    import starmap_ros.core.metrics, starmap_ros.runtime.model_spec, starmap_ros.core.viewpoint
    from starmap_ros.core.viewpoint import estimate_rotation
    out = np.zeros((5, 16, 16), np.float32)
    for i, (r, c) in enumerate([(3, 3), (3, 12), (12, 3), (12, 12), (8, 8)]):
        out[0, r, c] = 1.0
        out[1:4, r, c] = [[-.4, .4, -.4, .4, 0][i], [.4, .4, -.4, -.4, 0][i], [0, 0, 0, 0, .3][i]]
    assert estimate_rotation(out) is not None
    assert "torch" not in sys.modules
    print("ok")
""")


def test_core_runs_without_torch():
    result = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("ok")
