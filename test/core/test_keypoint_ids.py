"""Nearest-template keypoint identities and the templates JSON."""

import json

import numpy as np
import pytest

from starmap_ros.core.keypoint_ids import (
    Template,
    assign_keypoint_ids,
    load_templates,
    templates_from_json,
    templates_to_json,
)

TEMPLATE = Template("chair", ("seat_fl", "seat_fr", "back_top"),
                    np.array([[-0.4, -0.4, 0.0], [0.4, -0.4, 0.0], [0.0, 0.4, 0.5]]))


def test_nearest_assignment_and_distances():
    ids, dist = assign_keypoint_ids([[-0.38, -0.41, 0.01], [0.1, 0.35, 0.45], [0.41, -0.4, 0.0]], TEMPLATE)
    assert ids.tolist() == [0, 2, 1]
    assert dist[0] == pytest.approx(np.linalg.norm([0.02, -0.01, 0.01]))


def test_cut_off_and_non_finite():
    ids, dist = assign_keypoint_ids([[0.0, 0.0, -0.5], [np.nan, 0, 0]], TEMPLATE, max_distance=0.2)
    assert ids.tolist() == [-1, -1] and np.isinf(dist[1])


def test_empty_inputs():
    ids, dist = assign_keypoint_ids(np.zeros((0, 3)), TEMPLATE)
    assert ids.shape == (0,) and dist.shape == (0,)


def test_json_round_trip(tmp_path):
    path = tmp_path / "templates.json"
    path.write_text(json.dumps(templates_to_json({"chair": TEMPLATE})))
    loaded = load_templates(path)
    assert loaded["chair"].names == TEMPLATE.names
    np.testing.assert_allclose(loaded["chair"].points, TEMPLATE.points)


def test_bad_templates():
    with pytest.raises(ValueError, match="categories"):
        templates_from_json({"chair": {}})
    with pytest.raises(ValueError, match="chair"):
        templates_from_json({"categories": {"chair": {"names": ["a", "b"], "points": [[0, 0, 0]]}}})
    with pytest.raises(ValueError, match="does not exist"):
        load_templates("/nonexistent/templates.json")


def test_nearest_template_points_ignore_the_cut_off_and_mark_non_finite_points():
    from starmap_ros.core.keypoint_ids import Template, nearest_template_points

    template = Template("box", ("a", "b"), np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    canview = np.array([[0.1, 0.0, 0.0], [0.8, 0.3, 0.0], [np.nan, 0.0, 0.0], [5.0, 5.0, 5.0]])
    nearest = nearest_template_points(canview, template)
    np.testing.assert_array_equal(nearest[[0, 1, 3]], template.points[[0, 1, 1]])
    assert np.all(np.isnan(nearest[2]))
    assert nearest_template_points(np.zeros((0, 3)), template).shape == (0, 3)
