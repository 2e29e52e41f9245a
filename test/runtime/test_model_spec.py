"""The model interface spec: metadata round trip, validation and normalisation."""

from pathlib import Path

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


def test_for_model_serialises_config_and_templates():
    templates = {"categories": {"mug": {"names": ["rim", "handle"], "points": [[0.0, 0.1, 0.4], [0.5, 0.0, 0.0]]}}}
    spec = ModelSpec.for_model(64, 16, config={"preset": "tiny", "data": Path("/tmp/cache")}, templates=templates)
    assert (spec.input_size, spec.output_size, spec.mean, spec.std) == (64, 16, IMAGENET_MEAN, IMAGENET_STD)
    assert spec.config() == {"preset": "tiny", "data": "/tmp/cache"}  # a Path is written as its text
    assert spec.templates() == templates and " " not in spec.templates_json  # compact JSON
    assert ModelSpec.from_metadata(spec.to_metadata()) == spec
    bare = ModelSpec.for_model(32, 8)
    assert bare.config() == {} and bare.templates() == {"categories": {}}


def test_for_model_rejects_bad_templates_and_sizes():
    with pytest.raises(ValueError, match="categories"):
        ModelSpec.for_model(64, 16, templates={"mug": {}})
    with pytest.raises(ValueError, match="category 'mug' is malformed"):
        ModelSpec.for_model(64, 16, templates={"categories": {"mug": {"names": ["a"], "points": [[0, 0]]}}})
    with pytest.raises(ValueError, match="multiple"):
        ModelSpec.for_model(64, 15)
