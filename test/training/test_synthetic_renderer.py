"""The renderer draws where the camera model projects: pixel positions and depths agree."""

import numpy as np
import pytest

from starmap_ros.core.geometry import VIEW_TO_OPTICAL, rotation_from_viewpoint
from training.synthetic.categories import build_instance
from training.synthetic.renderer import Camera, Renderer, RenderItem, flat_shaded_arrays
from training.synthetic.scene import SceneObject, render_scene
from training.synthetic.shapes import Material, box
from training.synthetic.textures import texture_pool


@pytest.fixture(scope="module")
def renderer():
    r = Renderer(texture_pool(count=2, size=16))
    yield r
    r.close()


def marker(point, pixels: float, camera: Camera):
    """A flat square facing the camera at view-frame ``point``, about ``pixels`` wide in the image."""
    side = pixels * -point[2] / camera.focal
    return RenderItem(box(point, (side, side, 1e-3)), Material((1.0, 1.0, 1.0)), 0)


@pytest.mark.parametrize("width, height, focal", [(64, 48, 60.0), (96, 96, 140.0)])
def test_marker_centroids_match_projection(renderer, width, height, focal):
    camera = Camera(width, height, focal, width / 2 - 0.7, height / 2 + 0.3)
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(25):
        u, v, d = rng.uniform(8, width - 8), rng.uniform(8, height - 8), rng.uniform(1.5, 3.0)
        point = np.array([(u - camera.cx) * d / focal, -(v - camera.cy) * d / focal, -d])
        frame = renderer.render([marker(point, 8.0, camera)], camera)
        rows, cols = np.nonzero(frame.labels == 0)
        uv, z = camera.project(point[None])
        np.testing.assert_allclose(uv[0], (u, v))
        errors.append((cols.mean() - uv[0, 0], rows.mean() - uv[0, 1]))
        # The square's face sits 0.5 mm in front of its centre.
        np.testing.assert_allclose(frame.depth[rows, cols], z[0] - 5e-4, atol=1e-4)
    errors = np.array(errors)
    assert np.all(np.abs(errors.mean(axis=0)) < 0.15), errors.mean(axis=0)  # no half-pixel bias
    assert np.all(np.abs(errors) < 0.75)


def test_projection_uses_the_optical_frame():
    camera = Camera(100, 80, 50.0, 49.5, 39.5)
    point_view = np.array([0.2, 0.1, -2.0])
    uv, z = camera.project(point_view[None])
    optical = VIEW_TO_OPTICAL @ point_view
    assert z[0] == pytest.approx(optical[2])
    np.testing.assert_allclose(uv[0], camera.intrinsics()[:2] @ (optical / optical[2]))
    assert uv[0, 0] > camera.cx and uv[0, 1] < camera.cy  # right of and above the centre


def test_record_keypoints_are_where_markers_are_drawn(renderer):
    """Markers rendered at an object's keypoints land on the record's keypoints_2d."""
    camera = Camera(96, 96, 120.0, 47.2, 48.9)
    inst = build_instance("chair", 4)
    obj = SceneObject(inst, rotation_from_viewpoint(0.6, 0.4, 0.1), np.array([0.05, -0.02, -2.4]))
    _, (record,), _ = render_scene([obj], camera, renderer=renderer)
    for point, expected in zip(obj.to_view(inst.points), record.keypoints_2d):
        frame = renderer.render([marker(point, 6.0, camera)], camera)
        rows, cols = np.nonzero(frame.labels == 0)
        assert abs(cols.mean() - expected[0]) < 0.75 and abs(rows.mean() - expected[1]) < 0.75


def test_visible_front_keypoints_match_the_depth_buffer(renderer):
    """A cabinet seen from the front: the z-buffer at its front corners equals their optical depth."""
    camera = Camera(128, 128, 160.0, 63.5, 63.5)
    inst = build_instance("cabinet", 2)
    obj = SceneObject(inst, rotation_from_viewpoint(0.3, 0.35, 0.0), np.array([0.0, 0.0, -2.5]))
    _, (record,), frame = render_scene([obj], camera, renderer=renderer)
    _, z = camera.project(obj.to_view(inst.points))
    uv = np.asarray(record.keypoints_2d)
    for name in ("top_front_left", "top_front_right", "bottom_front_left", "bottom_front_right"):
        i = inst.names.index(name)
        assert record.visible[i]
        # Corners sit on silhouette edges: compare with the nearest covered pixel around the projection.
        c, r = np.floor(uv[i]).astype(int)
        window = frame.depth[r - 1:r + 3, c - 1:c + 3]
        covered = window[np.isfinite(window)]
        assert covered.size and np.min(np.abs(covered - z[i])) < 0.02


def test_camera_rejects_bad_parameters():
    with pytest.raises(ValueError, match="camera"):
        Camera(0, 10, 10.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="camera"):
        Camera(10, 10, -1.0, 0.0, 0.0)


def test_flat_shaded_arrays_share_coplanar_corners():
    mesh = box((0.0, 0.0, 0.0), (1.0, 2.0, 3.0))
    vertices, normals, uvs, indices = flat_shaded_arrays(mesh, None, 1.0)
    assert len(vertices) == 24 and len(indices) == 36  # 4 corners per side instead of 6
    np.testing.assert_allclose(vertices[indices].reshape(-1, 3, 3), mesh.triangles())
    np.testing.assert_allclose(normals[indices[::3]], mesh.face_normals(), atol=1e-12)
    assert uvs.min() >= 0.0 and uvs.max() <= 1.0
