"""Detection windows: positives as the pyramid sees a sign, near misses and background that match nothing."""

from __future__ import annotations

import numpy as np
import pytest

from geosigns.detect.boxes import iou_matrix
from geosigns.detect.crops import crop_canvas, crop_window, sign_window, window_box
from geosigns.train import windows as win

BOX = (100.0, 80.0, 130.0, 110.0)


def test_positive_windows_stay_within_half_a_pyramid_step_and_half_a_stride() -> None:
    rng = np.random.default_rng(0)
    base = sign_window(BOX)
    found = win.box_windows(BOX, 200, rng)
    sides = np.array([w[2] - w[0] for w in found]) / (base[2] - base[0])
    assert sides.min() >= 1 / win.SIZE_JITTER - 1e-9 and sides.max() <= win.SIZE_JITTER + 1e-9
    assert sides.min() < 0.9 and sides.max() > 1.1  # the jitter is used, not a constant
    centres = np.array([((w[0] + w[2]) / 2, (w[1] + w[3]) / 2) for w in found])
    offset = np.abs(centres - np.array([115.0, 95.0])).max(axis=1) / np.array([w[2] - w[0] for w in found])
    assert offset.max() <= win.SHIFT_JITTER + 1e-9
    # every positive window's box would be a correct detection (VOC: IoU > 0.5)
    ious = iou_matrix(np.stack([window_box(w) for w in found]), np.array([BOX]))[:, 0]
    assert ious.min() > 0.5


def test_near_misses_match_no_sign_and_lie_on_or_beside_it() -> None:
    rng = np.random.default_rng(1)
    other = np.array([BOX, (140.0, 80.0, 170.0, 110.0)])
    misses = win.near_miss_windows(BOX, other, 50, rng)
    assert len(misses) == 50
    boxes = np.stack([window_box(w) for w in misses])
    assert iou_matrix(boxes, other).max() < win.NEAR_MISS_IOU
    touching = iou_matrix(np.array(misses), np.array([BOX]))[:, 0] > 0
    assert touching.mean() > 0.8  # near misses, not random background
    # the sign with a rim (a composite around a pictogram) and its pictogram: just outside a match
    ious = iou_matrix(boxes, np.array([BOX]))[:, 0]
    sides = (boxes[:, 2] - boxes[:, 0]) / (BOX[2] - BOX[0])
    assert ((ious > 0.3) & (sides > 1.4)).sum() >= 5
    assert ((ious > 0.3) & (sides < 0.75)).sum() >= 5


def test_background_windows_touch_no_box_and_fit_the_image() -> None:
    rng = np.random.default_rng(2)
    boxes = np.array([BOX])
    found = win.background_windows((240, 320), boxes, 100, rng)
    assert len(found) == 100
    arr = np.array(found)
    assert (arr[:, 0] >= 0).all() and (arr[:, 2] <= 320).all() and (arr[:, 3] <= 240).all()
    assert (iou_matrix(arr, boxes) == 0).all()
    assert win.background_windows((15, 15), boxes, 5, rng) == []  # smaller than any window


def test_image_windows_label_and_cut_canvases_around_the_window() -> None:
    rng = np.random.default_rng(3)
    image = np.zeros((240, 320, 3), np.uint8)
    image[80:110, 100:130] = (200, 0, 0)
    out = win.image_windows(image, np.array([BOX]), ["DE:267"], rng, "toy", per_box=4, canvas_px=40)
    assert out.patches.shape[1:] == (40, 40, 3)
    counts = out.counts()
    assert counts["DE:267"] == 4 and counts["background"] == 1 + 2
    red = out.patches[out.labels == "DE:267"][:, 16:24, 16:24, 0]
    assert red.min() > 150  # the sign sits in the middle of its canvases
    with pytest.raises(ValueError):
        win.image_windows(image, np.array([BOX]), [], rng, "toy")


def test_crop_canvas_centres_the_window_in_its_context() -> None:
    image = np.random.default_rng(4).integers(0, 255, (200, 200, 3)).astype(np.uint8)
    window = (40.0, 40.0, 104.0, 104.0)
    canvas = crop_canvas(image, window, 40)
    assert canvas.shape == (40, 40, 3)
    assert np.array_equal(crop_canvas(image, window, 32), crop_window(image, window))
    inner = crop_window(image, (32.0, 32.0, 112.0, 112.0), 40)
    assert np.array_equal(canvas, inner)
