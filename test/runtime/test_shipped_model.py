"""The shipped models load and work: ``starmap_ros/models/starmap_default.onnx`` and its INT8 sibling.

Checked: the ModelSpec in the file's metadata (sizes, normalisation, channel order, category templates, the
recipe in the training config: the numbers of models/MODEL_CARD.md), one output on a fixed input (a rendered
synthetic object, seeded), and what a broken or untrained model would fail: the starmap channel peaks on the
object, ``StarMap()(image, box)`` answers with keypoints inside the box and an orientation, and over a few
rendered objects of trained categories the median rotation error is far below a random guess (the median
geodesic error of a uniformly random rotation is about 126 degrees; the card reports 15.9 on the test split).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from starmap_ros import StarMap
from starmap_ros.core.crop import crop_transform_for_box, warp_crop
from starmap_ros.core.geometry import rotation_error, rotation_from_viewpoint
from starmap_ros.runtime.package_files import DEFAULT_MODEL, find_package_file
from starmap_ros.runtime.session import StarMapSession

SHIPPED = find_package_file(DEFAULT_MODEL)
MODELS = {"fp32": SHIPPED, "int8": SHIPPED.with_name(SHIPPED.stem + "_int8.onnx")}
SEEN = ("aeroplane", "bench", "bicycle", "bottle", "bus", "cabinet", "car", "chair", "diningtable", "sofa",
        "tvmonitor")  # the categories of the test split, models/MODEL_CARD.md
NOVEL = ("bed", "bookshelf", "boat")
EXTRA = ("motorbike", "train")  # trained on since the tenth run (make campaign-data-extra)
SAMPLES = ("car", "chair", "sofa", "bus", "aeroplane", "bicycle", "bench", "tvmonitor")


@pytest.fixture(scope="module")
def rendered():
    """(image (256, 256, 3) uint8, record) per category of SAMPLES, rendered with fixed seeds."""
    pytest.importorskip("pybullet", reason="rendering needs pybullet (the train extra)")
    from training.synthetic.scene import generate_sample

    return [generate_sample(category, np.random.default_rng(seed)) for seed, category in enumerate(SAMPLES)]


@pytest.mark.parametrize("precision", sorted(MODELS))
def test_shipped_model_metadata(precision):
    session = StarMapSession(MODELS[precision], threads=1)
    spec = session.spec
    assert (spec.input_size, spec.output_size) == (224, 56)  # the lite0_224 preset
    assert spec.channels == ("starmap", "canview_x", "canview_y", "canview_z", "depth")
    np.testing.assert_allclose(spec.mean, (0.485, 0.456, 0.406))  # ImageNet (the graph maps it to Lite0's own)
    np.testing.assert_allclose(spec.std, (0.229, 0.224, 0.225))
    model_config = json.loads(spec.config_json)["model_config"]
    assert model_config == {"network": "lite0", "input_size": 224, "output_size": 56, "decoder_widths": [128, 64, 64],
                            "skips": True, "pretrained": True, "early_stages": 3, "early_lr_scale": 0.1,
                            "frozen_stages": 0, "out_channels": 5}
    categories = json.loads(spec.templates_json)["categories"]
    assert set(categories) == set(SEEN) | set(NOVEL) | set(EXTRA)
    for name, template in categories.items():
        points = np.asarray(template["points"], float)
        assert points.ndim == 2 and points.shape[1] == 3 and len(points) == len(template["names"]) >= 4, name
        assert np.abs(points).max() <= 0.6, f"{name}: template points leave the unit canonical box"


def _crop(image: np.ndarray, box, size: int) -> np.ndarray:
    return warp_crop(image, crop_transform_for_box(np.asarray(box, float), size, 1.5, image.shape))


@pytest.mark.parametrize("precision", sorted(MODELS))
def test_shipped_model_output_on_a_rendered_object(precision, rendered):
    session = StarMapSession(MODELS[precision], threads=1)
    image, record = rendered[0]
    size, grid = session.spec.input_size, session.spec.output_size
    batch = session.spec.normalize(_crop(image, record.box, size)[None])
    assert batch.shape == (1, 3, size, size) and batch.dtype == np.float32
    out = session.run(batch)
    assert out.shape == (1, 5, grid, grid) and np.isfinite(out).all()
    starmap = out[0, 0]
    peak = np.unravel_index(np.argmax(starmap), starmap.shape)
    assert starmap[peak] > 0.05, f"no starmap peak above the paper's threshold (max {starmap.max():.3f})"
    # the object fills the crop's middle two thirds (side = 1.5 x the box): so should the peak
    border = grid // 8
    assert all(border <= index < grid - border for index in peak), f"the strongest peak {peak} lies at the border"
    blank = session.run(session.spec.normalize(np.full((1, size, size, 3), 127, np.uint8)))
    assert blank[0, 0].max() < starmap.max(), "a flat grey crop peaks as high as the object"


@pytest.mark.parametrize("precision", sorted(MODELS))
def test_shipped_model_estimates_rendered_objects(precision, rendered):
    starmap = StarMap(MODELS[precision], threads=1)
    errors = []
    for image, record in rendered:
        result = starmap(image, np.array([record.box]))
        (obj,) = result.objects
        assert obj.status == "ok" and obj.has_estimate and obj.num_keypoints >= 3, (record.category, obj.status)
        x0, y0, x1, y1 = record.box
        margin = 0.25 * max(x1 - x0, y1 - y0)  # peaks may sit on parts just outside a tight box
        xy = obj.keypoints_xy
        inside = ((xy[:, 0] > x0 - margin) & (xy[:, 0] < x1 + margin)
                  & (xy[:, 1] > y0 - margin) & (xy[:, 1] < y1 + margin))
        # peaks may sit on the crop border for a part outside a tight box (lite0_128 did on a tvmonitor): most, not all
        assert inside.mean() >= 0.8, (record.category, xy[~inside])
        view = record.viewpoint
        truth = rotation_from_viewpoint(view.azimuth, view.elevation, view.theta)
        errors.append(np.degrees(rotation_error(obj.rotation_view, truth)))
    assert np.median(errors) < 60.0, f"median rotation error {np.median(errors):.1f} deg: {np.round(errors)}"
