"""Per-crop cost of the perspective-correct crop against the affine one (issue 14).

Each case builds the crop of every box of a frame and warps it into a preallocated batch, exactly as
``StarMapPipeline.prepare_crops`` does (normalisation excluded: it is the same for both):

- ``affine``: ``crop.crop_transform_for_box`` + one ``cv2.warpAffine`` per crop (today's crop);
- ``perspective``: ``perspective.perspective_crop_for_box`` (R_v, the virtual side) + one
  ``cv2.warpPerspective`` per crop, for a distortion-free calibration;
- ``perspective_plumb_bob``: the same with plumb_bob distortion: box points undistorted with
  ``cv2.undistortPoints`` and the crop resampled through the distortion model (a per-pixel map + ``cv2.remap``).

The cases run interleaved (``timing.measure_interleaved``) on the same random boxes of a frame of the given
image size; figures are milliseconds per crop (median, min, max over repeats) and the ratio of each case's
median to the affine one's.
"""

from __future__ import annotations

import cv2
import numpy as np

from bench.timing import measure_interleaved, scaled, summarize
from starmap_ros.core.crop import crop_transform_for_box
from starmap_ros.core.intrinsics import PinholeIntrinsics
from starmap_ros.core.perspective import perspective_crop_for_box

CASES = ("affine", "perspective", "perspective_plumb_bob")
PLUMB_BOB = (-0.28, 0.09, 0.0005, -0.0004, -0.012)  # a typical wide-angle lens


def _frame(width: int, height: int, boxes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random RGB frame (height, width, 3) uint8 and ``boxes`` random boxes (N, 4) inside it."""
    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur(rng.integers(0, 256, (height, width, 3), dtype=np.uint8), (0, 0), 2.0)
    sides = rng.uniform(0.08, 0.3, boxes) * min(width, height)
    x0 = rng.uniform(0, width - sides)
    y0 = rng.uniform(0, height - sides)
    return image, np.stack([x0, y0, x0 + sides, y0 + sides * rng.uniform(0.6, 1.0, boxes)], axis=1)


def _cropper(image: np.ndarray, xyxy: np.ndarray, size: int, camera: PinholeIntrinsics | None):
    """A call that crops every box into one batch (the pipeline's loop), with ``camera`` for perspective."""
    batch = np.empty((len(xyxy), size, size, 3), dtype=np.uint8)

    def crop_all() -> None:
        for i, box in enumerate(xyxy):
            if camera is None:
                transform = crop_transform_for_box(box, size, 1.5, image.shape)
            else:
                transform = perspective_crop_for_box(box, size, camera, 1.5, image.shape)
            transform.warp(image, out=batch[i])

    return crop_all


def run(sizes=((640, 480), (1280, 720)), crop_size: int = 256, boxes: int = 8, repeats: int = 30,
        fov_deg: float = 90.0, seed: int = 0) -> list[dict]:
    """One row per (image size, case): image "WxH", crop_size px, boxes per frame, horizontal fov_deg of the
    camera, per_crop_ms {median, min, max, n} and ratio_to_affine (median / the affine median)."""
    if repeats < 1 or boxes < 1 or crop_size < 1:
        raise ValueError(f"crop_cost.run: repeats, boxes and crop_size must be >= 1, got {repeats}, {boxes}, "
                         f"{crop_size}")
    rows = []
    for width, height in sizes:
        image, xyxy = _frame(width, height, boxes, seed)
        pinhole = PinholeIntrinsics.from_horizontal_fov(np.deg2rad(fov_deg), width, height)
        distorted = PinholeIntrinsics.from_matrix(pinhole.matrix(), PLUMB_BOB, "plumb_bob", (width, height))
        cameras = {"affine": None, "perspective": pinhole, "perspective_plumb_bob": distorted}
        cases = {name: _cropper(image, xyxy, crop_size, camera) for name, camera in cameras.items()}
        times = measure_interleaved(cases, repeats, warmup=2)
        per_crop = {name: scaled(summarize(times[name]), 1.0 / boxes) for name in CASES}
        for name in CASES:
            rows.append({"image": f"{width}x{height}", "case": name, "crop_size": int(crop_size),
                         "boxes": int(boxes), "fov_deg": float(fov_deg), "per_crop_ms": per_crop[name],
                         "ratio_to_affine": per_crop[name]["median"] / per_crop["affine"]["median"]})
    return rows


def format_rows(rows: list[dict]) -> str:
    """A plain-text table of ``run``'s rows."""
    lines = [f"{'image':>10} {'case':>22} {'crop':>5} {'ms/crop':>8} {'min':>7} {'max':>7} {'x affine':>8}"]
    for r in rows:
        t = r["per_crop_ms"]
        lines.append(f"{r['image']:>10} {r['case']:>22} {r['crop_size']:>5} {t['median']:8.3f} {t['min']:7.3f} "
                     f"{t['max']:7.3f} {r['ratio_to_affine']:8.2f}")
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_rows(run()))
