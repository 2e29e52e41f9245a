"""Scene annotations: self-occlusion, occluders, truncation, depth sign, record consistency, determinism."""

import numpy as np
import pytest

from starmap_ros.core.geometry import rotation_from_viewpoint
from training.synthetic.categories import build_instance
from training.synthetic.renderer import Camera, Renderer
from training.synthetic.scene import Occluder, SceneObject, generate_sample, render_scene
from training.synthetic.shapes import Material, box
from training.synthetic.textures import texture_pool

CAMERA = Camera(96, 96, 130.0, 47.5, 47.5)


@pytest.fixture(scope="module")
def renderer():
    r = Renderer(texture_pool(count=4, size=16))
    yield r
    r.close()


def posed(category, seed, azimuth_deg, elevation_deg, translation=(0.0, 0.0, -2.5)):
    inst = build_instance(category, seed)
    rotation = rotation_from_viewpoint(np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg), 0.0)
    return SceneObject(inst, rotation, np.asarray(translation, dtype=float))


def visibility(record):
    return dict(zip(record.keypoint_names, record.visible))


def test_front_keypoints_are_hidden_from_behind(renderer):
    """A cabinet (a solid box) seen from the back: its front bottom corners must be invisible."""
    front = posed("cabinet", 3, 0.0, 15.0)
    back = posed("cabinet", 3, 180.0, 15.0)
    _, (rec_front,), _ = render_scene([front], CAMERA, renderer=renderer)
    _, (rec_back,), _ = render_scene([back], CAMERA, renderer=renderer)
    for side in ("left", "right"):
        assert visibility(rec_front)[f"bottom_front_{side}"]
        assert not visibility(rec_back)[f"bottom_front_{side}"]
        assert visibility(rec_back)[f"bottom_back_{side}"]
        assert not visibility(rec_front)[f"bottom_back_{side}"]
    assert not rec_back.occluded  # hidden by the object itself, not by another body


def test_far_side_wheels_of_a_car_are_hidden(renderer):
    """Seen from its left (azimuth 90 deg), a car's right hub caps are behind the body."""
    _, (record,), _ = render_scene([posed("car", 5, 90.0, 10.0)], CAMERA, renderer=renderer)
    vis = visibility(record)
    assert vis["wheel_front_left"] and vis["wheel_back_left"]
    assert not vis["wheel_front_right"] and not vis["wheel_back_right"]


def test_an_occluder_hides_keypoints_and_sets_occluded(renderer):
    obj = posed("cabinet", 3, 20.0, 15.0)
    wall = box((0.0, 0.0, -1.2), (2.0, 2.0, 0.05))  # covers the whole view, in front of the object
    occluder = Occluder(wall, Material((0.5, 0.5, 0.5)), wall.vertices)
    _, (record,), frame = render_scene([obj], CAMERA, occluders=[occluder], renderer=renderer)
    assert not any(record.visible) and record.occluded
    assert record.extra["hidden_by_other"] > 0 and record.extra["visible_pixels"] == 0
    assert np.all(frame.labels != 0)


def test_the_nearer_object_occludes_the_farther(renderer):
    near = posed("cabinet", 1, 30.0, 10.0, (0.0, 0.0, -2.0))
    far = posed("cabinet", 2, 30.0, 10.0, (0.0, 0.0, -4.0))
    _, (rec_near, rec_far), frame = render_scene([near, far], CAMERA, renderer=renderer)
    assert not rec_near.occluded and rec_far.occluded
    assert set(np.unique(frame.labels)) <= {-1, 0, 1}
    assert rec_far.extra["visible_pixels"] < rec_near.extra["visible_pixels"]


def test_truncation_and_out_of_image_keypoints(renderer):
    shifted = posed("cabinet", 3, 20.0, 15.0, (0.9, 0.0, -2.5))  # centre far right of the image
    _, (record,), _ = render_scene([shifted], CAMERA, renderer=renderer)
    xy = np.asarray(record.keypoints_2d)
    outside = xy[:, 0] >= CAMERA.width - 0.5
    assert record.truncated and outside.any()
    assert not np.asarray(record.visible)[outside].any()


def test_record_fields_are_consistent(renderer):
    obj = posed("chair", 7, 35.0, 20.0, (0.05, -0.03, -2.6))
    _, (record,), frame = render_scene([obj], CAMERA, renderer=renderer)
    arrays = record.arrays()
    np.testing.assert_allclose(record.rotation(), obj.rotation, atol=1e-9)
    # Re-projecting the canonical keypoints with the record's own fields gives its keypoints_2d.
    view = arrays["canonical"] @ record.rotation().T + np.asarray(record.extra["translation"])
    optical = view * [1.0, -1.0, -1.0]
    pix = optical @ np.asarray(record.intrinsics).T
    np.testing.assert_allclose(pix[:, :2] / pix[:, 2:], arrays["xy"], atol=1e-3)
    # Depth: view-frame z relative to the centre, in pixels at the centre's depth; positive toward the camera.
    expected = (view[:, 2] - obj.translation[2]) * record.viewpoint.focal / record.viewpoint.distance
    np.testing.assert_allclose(arrays["depth_px"], expected, atol=1e-3)
    assert record.viewpoint.distance == pytest.approx(2.6)
    rows, cols = np.nonzero(frame.labels == 0)
    assert record.box == (cols.min(), rows.min(), cols.max(), rows.max())
    assert record.image_size == (CAMERA.width, CAMERA.height)


def test_front_keypoints_have_positive_depth(renderer):
    """From the front (azimuth 0) the chair's front seat corners are nearer than its centre, its back farther;
    from behind the signs swap."""
    for azimuth, sign in ((0.0, 1.0), (180.0, -1.0)):
        _, (record,), _ = render_scene([posed("chair", 2, azimuth, 0.0)], CAMERA, renderer=renderer)
        depth = dict(zip(record.keypoint_names, record.keypoint_depth_px))
        assert sign * depth["seat_front_left"] > 0 > sign * depth["back_top_left"]


def test_generate_sample_is_deterministic_and_complete(renderer):
    image_a, rec_a = generate_sample("bicycle", np.random.default_rng(5), size=64, renderer=renderer)
    image_b, rec_b = generate_sample("bicycle", np.random.default_rng(5), size=64, renderer=renderer)
    np.testing.assert_array_equal(image_a, image_b)
    assert rec_a == rec_b and rec_a.to_json() == rec_b.to_json()
    assert image_a.shape == (64, 64, 3) and image_a.dtype == np.uint8
    assert rec_a.category == "bicycle" and rec_a.instance.startswith("bicycle-")
    assert sum(rec_a.visible) >= 3
    image_c, _ = generate_sample("bicycle", np.random.default_rng(6), size=64, renderer=renderer)
    assert not np.array_equal(image_a, image_c)


def test_visible_keypoints_lie_on_the_object_or_its_edge(renderer):
    """Over random samples, a visible keypoint projects onto (or within a pixel of) the object's mask."""
    for seed in range(12):
        rng = np.random.default_rng(seed)
        category = ("chair", "car", "sofa", "aeroplane")[seed % 4]
        _, record = generate_sample(category, rng, size=64, renderer=renderer)
        x0, y0, x1, y1 = record.box
        for (u, v), vis in zip(record.keypoints_2d, record.visible):
            if vis:
                assert x0 - 1.5 <= u <= x1 + 1.5 and y0 - 1.5 <= v <= y1 + 1.5
