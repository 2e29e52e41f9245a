"""The model interface spec: metadata round trip, validation and normalisation."""

import numpy as np
import pytest

from starmap_ros.runtime.model_spec import CHANNELS, IMAGENET_MEAN, IMAGENET_STD, ModelSpec


def test_metadata_round_trip():
    spec = ModelSpec(128, 32, config_json='{"preset": "cpu_small"}')
    back = ModelSpec.from_metadata(spec.to_metadata())
    assert back == spec and back.config() == {"preset": "cpu_small"}


def test_missing_and_bad_metadata():
    with pytest.raises(ValueError, match="training.export"):
        ModelSpec.from_metadata({})
    meta = ModelSpec(64, 16).to_metadata()
    meta["starmap.channels"] = '["a"]'
    with pytest.raises(ValueError, match="channels"):
        ModelSpec.from_metadata(meta)
    with pytest.raises(ValueError, match="multiple"):
        ModelSpec(100, 30)


def test_normalize_matches_formula():
    spec = ModelSpec(8, 2)
    crops = np.random.default_rng(0).integers(0, 256, size=(2, 8, 8, 3), dtype=np.uint8)
    x = spec.normalize(crops)
    assert x.shape == (2, 3, 8, 8) and x.dtype == np.float32
    expected = (crops[1, 3, 4, 2] / 255.0 - IMAGENET_MEAN[2]) / IMAGENET_STD[2]
    assert x[1, 2, 3, 4] == pytest.approx(expected, abs=1e-5)
    assert len(CHANNELS) == 5
    with pytest.raises(ValueError, match="RGB"):
        spec.normalize(np.zeros((1, 8, 8), np.uint8)[..., None])
