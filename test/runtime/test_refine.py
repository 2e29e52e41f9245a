"""FrameRefiner: confidence and covariance, track ids, min_confidence and the SO(3) filter on pipeline results."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starmap_ros.core.boxes import Boxes
from starmap_ros.core.confidence import FEATURE_NAMES, ConfidenceModel
from starmap_ros.core.crop import crop_transform_for_box
from starmap_ros.core.geometry import matrix_from_quaternion, quaternion_from_matrix, rot_x, rot_z, rotation_error
from starmap_ros.core.so3_filter import FilterConfig
from starmap_ros.runtime.refine import FrameRefiner, RefineConfig, confidence_model_path, load_confidence_model
from starmap_ros.runtime.results import STATUS_LOW_CONFIDENCE, STATUS_OK, FrameResult, FrameTiming, ObjectResult

IMAGE_SHAPE = (480, 640)
CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
FLIP = np.diag([1.0, -1.0, -1.0])
BASE = rot_x(0.4) @ rot_z(1.1)


def solved_object(index: int, box, rotation_optical, residual: float, rng=None) -> ObjectResult:
    """An ObjectResult as the pipeline makes it for an affine crop: the cube's corners seen with this optical
    rotation (view points 0.4 R q + (0.5, 0.5, 0) in crop-side units), mapped back to image pixels."""
    transform = crop_transform_for_box(np.asarray(box, float), 64, 1.5, IMAGE_SHAPE)
    view = FLIP @ np.asarray(rotation_optical)
    points = 0.4 * CORNERS @ view.T + np.array([0.5, 0.5, 0.0])
    if rng is not None:
        points = points + rng.normal(0.0, 0.05, points.shape)
    crop_xy = np.column_stack([points[:, 0] * 64 - 0.5, (1.0 - points[:, 1]) * 64 - 0.5])
    return ObjectResult(index, np.asarray(box, float), "box", "box", 1.0, STATUS_OK,
                        transform.crop_to_image(crop_xy), np.full(8, 0.8), np.arange(8), CORNERS.copy(),
                        points[:, 2].copy(), rotation_view=view, rotation_optical=np.asarray(rotation_optical),
                        quaternion=quaternion_from_matrix(rotation_optical), scale=0.4, residual=residual,
                        transform=transform)


def rejected_object(index: int) -> ObjectResult:
    return ObjectResult(index, np.array([np.nan, 0, 10, 10]), "box", "box", 1.0, "rejected_box:non_finite",
                        np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))


def frame_of(objects) -> FrameResult:
    return FrameResult(list(objects), {}, FrameTiming(), IMAGE_SHAPE)


def residual_model() -> ConfidenceModel:
    """P = sigmoid(2 - 50 * residual): about 0.88 at residual 0, 0.05 at residual 0.1 (crop-side units)."""
    weights = np.zeros(len(FEATURE_NAMES))
    weights[FEATURE_NAMES.index("residual")] = -50.0
    covariance = [np.diag([0.5, 0.4, 0.3]), np.array([[0.02, 0.005, 0], [0.005, 0.01, 0], [0, 0, 0.01]])]
    return ConfidenceModel(FEATURE_NAMES, np.zeros(len(FEATURE_NAMES)), np.ones(len(FEATURE_NAMES)), weights, 2.0,
                           [0.1, 0.9], covariance)


BOX_A, BOX_B = [100, 100, 200, 220], [300, 120, 420, 230]


def test_refine_adds_confidence_psd_covariance_and_track_ids():
    refiner = FrameRefiner(residual_model())
    frame = frame_of([solved_object(0, BOX_A, BASE, 0.0), solved_object(1, BOX_B, rot_z(2.0), 0.1),
                      rejected_object(2)])
    first = refiner.refine(frame, None, 0)
    good, bad, rejected = first.objects
    assert good.confidence == pytest.approx(1 / (1 + math.exp(-2.0)), abs=1e-9)
    assert bad.confidence == pytest.approx(1 / (1 + math.exp(3.0)), abs=1e-9)
    for obj in (good, bad):
        cov = obj.rotation_covariance
        assert cov.shape == (3, 3) and np.allclose(cov, cov.T) and np.linalg.eigvalsh(cov).min() >= -1e-12
    assert np.trace(good.rotation_covariance) < np.trace(bad.rotation_covariance)  # surer -> tighter
    assert rejected.confidence is None and rejected.track_id is None and rejected.rotation_covariance is None
    assert good.track_id != bad.track_id and {good.track_id, bad.track_id} <= {0, 1}
    moved = frame_of([solved_object(0, np.add(BOX_A, 3), BASE, 0.0), solved_object(1, np.add(BOX_B, -2),
                                                                                   rot_z(2.0), 0.1)])
    second = refiner.refine(moved, None, 100_000_000)
    assert [o.track_id for o in second.objects] == [good.track_id, bad.track_id]
    np.testing.assert_array_equal(second.objects[0].rotation_optical, BASE)  # no filter: raw orientation
    assert second.objects[0].raw_rotation_optical is None


def test_detection_ids_carry_tracks_across_swapped_boxes():
    refiner = FrameRefiner()
    objects = [solved_object(0, BOX_A, BASE, 0.0), solved_object(1, BOX_B, BASE, 0.0)]
    first = refiner.refine(frame_of(objects), Boxes([BOX_A, BOX_B], [1, 1], ("box", "box"), ("a", "b")), 0)
    swapped = [solved_object(0, BOX_B, BASE, 0.0), solved_object(1, BOX_A, BASE, 0.0)]
    second = refiner.refine(frame_of(swapped), Boxes([BOX_B, BOX_A], [1, 1], ("box", "box"), ("b", "a")), 10)
    assert [o.track_id for o in second.objects] == [o.track_id for o in first.objects][::-1]


def test_min_confidence_hides_low_confidence_estimates():
    refiner = FrameRefiner(residual_model(), RefineConfig(min_confidence=0.5))
    out = refiner.refine(frame_of([solved_object(0, BOX_A, BASE, 0.0), solved_object(1, BOX_B, BASE, 0.1)]))
    good, bad = out.objects
    assert good.has_estimate and good.status == STATUS_OK
    assert not bad.has_estimate and bad.status == STATUS_LOW_CONFIDENCE
    assert bad.quaternion is None and bad.rotation_view is None
    np.testing.assert_array_equal(bad.raw_rotation_optical, BASE)
    assert bad.confidence < 0.5 and out.low_confidence == 1 and out.num_estimates == 1


def test_so3_filter_replaces_the_orientation_and_keeps_the_raw_one():
    config = RefineConfig(temporal_filter="so3", filter=FilterConfig(gain=0.5, follow_angle=None))
    refiner = FrameRefiner(None, config)  # no model: every measurement has weight 1
    refiner.refine(frame_of([solved_object(0, BOX_A, BASE, 0.0)]), None, 0)
    turned = rot_z(math.radians(10.0)) @ BASE
    obj = refiner.refine(frame_of([solved_object(0, BOX_A, turned, 0.0)]), None, 100_000_000).objects[0]
    expected = rot_z(math.radians(5.0)) @ BASE  # half-way along the geodesic about the optical z axis
    assert rotation_error(obj.rotation_optical, expected) < 1e-9
    np.testing.assert_allclose(matrix_from_quaternion(obj.quaternion), expected, atol=1e-9)
    np.testing.assert_allclose(obj.rotation_view, FLIP @ expected, atol=1e-12)
    np.testing.assert_array_equal(obj.raw_rotation_optical, turned)
    unfiltered = FrameRefiner(None, RefineConfig(filter=FilterConfig(gain=0.5)))
    unfiltered.refine(frame_of([solved_object(0, BOX_A, BASE, 0.0)]), None, 0)
    raw = unfiltered.refine(frame_of([solved_object(0, BOX_A, turned, 0.0)]), None, 100_000_000).objects[0]
    np.testing.assert_array_equal(raw.rotation_optical, turned)


def test_without_a_model_confidence_is_none_and_the_note_says_so(tmp_path):
    model_path = tmp_path / "m.onnx"
    refiner = FrameRefiner.for_model(model_path, RefineConfig(min_confidence=0.9))
    assert str(confidence_model_path(model_path)) in refiner.note and "min_confidence" in refiner.note
    obj = refiner.refine(frame_of([solved_object(0, BOX_A, BASE, 0.1)])).objects[0]
    assert obj.confidence is None and obj.rotation_covariance is None and obj.has_estimate  # nothing hidden


def test_the_model_beside_the_onnx_file_is_found_and_a_broken_one_is_an_error(tmp_path):
    model_path = tmp_path / "m.onnx"
    residual_model().save(tmp_path / "m.confidence.json")
    model, note = load_confidence_model(model_path)
    assert model == residual_model() and "m.confidence.json" in note
    (tmp_path / "m.confidence.json").write_text("{\"format\": \"other\"}")
    with pytest.raises(ValueError, match="m.confidence.json"):
        load_confidence_model(model_path)
    with pytest.raises(ValueError, match="does not exist"):
        load_confidence_model(model_path, tmp_path / "missing.json")


def test_refine_config_rejects_bad_settings():
    with pytest.raises(ValueError, match="temporal_filter"):
        RefineConfig(temporal_filter="kalman")
    with pytest.raises(ValueError, match="min_confidence"):
        RefineConfig(min_confidence=1.5)


def test_the_facade_refines_every_call(tmp_path):
    """StarMap.from_runner with a confidence model and the so3 filter: the real pipeline's result, refined."""
    from starmap_ros import StarMap
    from starmap_ros.runtime.session import StarMapSession
    from test.runtime.test_pipeline import CELLS, EXACT, PLANAR_WEIGHTS, G, S, exact_box, paint_blobs
    from test.runtime.tiny_model import build_tiny_model

    session = StarMapSession(build_tiny_model(tmp_path / "planar.onnx", S, G, weights=PLANAR_WEIGHTS), threads=1)
    image = np.zeros((100, 140, 3), np.uint8)
    paint_blobs(image, (30, 20), CELLS)
    starmap = StarMap.from_runner(session, EXACT, refine=RefineConfig(temporal_filter="so3"),
                                  confidence_model=residual_model())
    first = starmap(image, [exact_box((30, 20))], stamp_ns=0).objects[0]
    second = starmap(image, [exact_box((30, 20))], stamp_ns=50_000_000).objects[0]
    assert first.has_estimate and first.track_id == second.track_id == 0
    assert first.confidence == pytest.approx(1 / (1 + math.exp(-2.0 + 50 * first.residual)), abs=1e-9)
    np.testing.assert_allclose(second.rotation_optical, second.raw_rotation_optical, atol=1e-9)  # same input
    plain = StarMap.from_runner(session, EXACT)(image, [exact_box((30, 20))]).objects[0]
    assert plain.confidence is None and plain.has_estimate and plain.raw_rotation_optical is None


@pytest.mark.parametrize("name", ["starmap_default", "starmap_default_int8"])
def test_the_shipped_models_have_a_confidence_model_beside_them(name):
    from starmap_ros.runtime.package_files import find_package_file

    onnx = find_package_file(f"models/{name}.onnx")
    model, note = load_confidence_model(onnx)
    assert model is not None and f"{name}.confidence.json" in note
    assert model.info["metrics"]["evaluated_on"] == "test"  # fitted by make confidence, measured held out
    probabilities = np.linspace(0.0, 1.0, 5)
    traces = [np.trace(model.rotation_covariance(p)) for p in probabilities]
    assert all(np.linalg.eigvalsh(model.rotation_covariance(p)).min() >= -1e-12 for p in probabilities)
    assert traces[0] > traces[-1]  # a surer estimate has the smaller expected error


def test_set_config_keeps_tracks_unless_the_filter_changes():
    refiner = FrameRefiner(residual_model())
    frame = frame_of([solved_object(0, BOX_A, BASE, 0.1)])
    first = refiner.refine(frame, None, 0).objects[0]
    refiner.set_config(RefineConfig(min_confidence=0.5))
    hidden = refiner.refine(frame, None, 10).objects[0]
    assert hidden.track_id == first.track_id and not hidden.has_estimate  # same track, new threshold
    refiner.set_config(RefineConfig(filter=FilterConfig(gain=0.9)))
    again = refiner.refine(frame, None, 20).objects[0]
    assert again.track_id == first.track_id + 1  # the old track is gone with the old settings; no id reused
    assert len(refiner.tracker.tracks) == 1
