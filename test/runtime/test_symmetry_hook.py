"""The runtime's symmetry hook: metadata round trip, one representative orientation, the symmetry named."""

from __future__ import annotations

import numpy as np
import pytest

from starmap_ros.core.geometry import rot_z, rotation_from_viewpoint
from starmap_ros.core.symmetry import Symmetry
from starmap_ros.runtime.model_spec import ModelSpec
from starmap_ros.runtime.pipeline import model_symmetries, symmetric_representative
from starmap_ros.runtime.results import ObjectResult


def test_metadata_round_trip_and_default():
    spec = ModelSpec.for_model(64, 16)
    assert "starmap.symmetries" not in spec.to_metadata() and model_symmetries(spec) == {}
    table = '{"bottle":"continuous|broken_by=label","diningtable":"discrete:2"}'
    back = ModelSpec.from_metadata({**spec.to_metadata(), "starmap.symmetries": table})
    assert back.symmetries() == {"bottle": "continuous|broken_by=label", "diningtable": "discrete:2"}
    assert model_symmetries(back)["diningtable"] == Symmetry.discrete(2)
    with pytest.raises(ValueError, match="symmetries metadata"):
        model_symmetries(ModelSpec.for_model(64, 16).__class__(64, 16, symmetries_json='{"x": "spiral"}'))


def test_representative_is_the_same_for_equivalent_estimates():
    r = rotation_from_viewpoint(0.7, 0.3, 0.05)
    two = Symmetry.discrete(2)
    assert np.allclose(symmetric_representative(r, two), symmetric_representative(r @ rot_z(np.pi), two))
    assert np.array_equal(symmetric_representative(r, Symmetry()), r)
    labelled = Symmetry.continuous("label")  # a seen label may be what fixed the azimuth: keep the estimate
    assert np.array_equal(symmetric_representative(r, labelled), r)
    plain = Symmetry.continuous()
    assert np.allclose(symmetric_representative(r, plain), symmetric_representative(r @ rot_z(1.1), plain))


def test_object_result_names_no_symmetry_by_default():
    empty = np.zeros((0,))
    result = ObjectResult(0, np.zeros(4), "c", "c", 1.0, "ok", np.zeros((0, 2)), empty, empty, np.zeros((0, 3)),
                          empty)
    assert result.symmetry == "none"
