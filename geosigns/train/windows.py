"""Detection windows cut from images with known boxes, the way the fully convolutional detector sees them.

The detector scores 32×32 windows on a grid of stride 4 over a pyramid of factor 1.3, and a window of
side s stands for the box that is its central ``SIGN_FRACTION`` (:data:`geosigns.detect.features`). So a
sign is seen by windows up to half a pyramid step too large or too small (×1.3^±½) and up to half a
stride off centre: those are its **positive** windows (:func:`box_windows`). A window much larger than the
sign, or on a part of it, or half beside it would give a box that matches nothing: **near misses**, taught
as background (:func:`near_miss_windows`), so that the best-scoring window of a sign is the one whose box
fits. Two kinds of near miss sit just outside the match (IoU 0.3–0.5): the sign with a rim of its
surroundings (×1.45–1.8) — what a composite sign around a pictogram looks like, so that a DE:237 does
not fire DE:244.1 — and its pictogram (×0.5–0.7 inside) — so that a DE:244.1 does not fire DE:237.
**Background** windows touch no box at all (:func:`background_windows`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from geosigns.detect.boxes import iou_matrix
from geosigns.detect.crops import crop_canvas, sign_window, window_box
from geosigns.detect.features import PATCH_PX
from geosigns.detect.model import BACKGROUND
from geosigns.train.examples import ExampleSet

SIZE_JITTER = 1.3**0.5
"""Positive windows are up to half a pyramid step (factor 1.3) larger or smaller than the sign's window."""
SHIFT_JITTER = 0.07
"""... and off centre by up to this fraction of their side (half the stride of 4 px is 6 % of 32 px)."""
NEAR_MISS_IOU = 0.5
"""A near-miss window's box overlaps every sign's by less than this: detections are matched at IoU > 0.5,
so a box from a near miss is a false box; positives (:func:`box_windows`) overlap by more than 0.6."""


class NearMiss(NamedTuple):
    """One kind of near miss: how often, its side as a multiple of the sign window's, and its centre
    shift as a fraction of its side (on either side of the centre when ``either_side``)."""

    odds: float
    size: tuple[float, float]
    shift: tuple[float, float]
    either_side: bool = False


NEAR_MISS_KINDS = (
    NearMiss(0.25, (1.8, 3.2), (-0.15, 0.15)),  # much larger: the sign small in its middle
    NearMiss(0.15, (0.35, 0.6), (-0.3, 0.3)),  # a part of the sign
    NearMiss(0.2, (0.7, 1.4), (0.4, 0.8), either_side=True),  # half beside it
    NearMiss(0.2, (1.45, 1.8), (-0.08, 0.08)),  # the sign with a rim of surroundings (a composite around it)
    NearMiss(0.2, (0.5, 0.7), (-0.15, 0.15)),  # its pictogram, inside it
)

Window = tuple[float, float, float, float]


def _jittered(window: Window, size: float, shift_x: float, shift_y: float) -> Window:
    x1, y1, x2, y2 = window
    side = (x2 - x1) * size
    cx, cy = (x1 + x2) / 2 + shift_x * side, (y1 + y2) / 2 + shift_y * side
    return cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2


def box_windows(box_xyxy: Sequence[float] | np.ndarray, n: int, rng: np.random.Generator) -> list[Window]:
    """``n`` windows that see the sign in ``box_xyxy`` as one window of the pyramid may (module docstring)."""
    base = sign_window(box_xyxy)
    out = []
    for _ in range(n):
        size = float(np.exp(rng.uniform(-np.log(SIZE_JITTER), np.log(SIZE_JITTER))))
        sx, sy = rng.uniform(-SHIFT_JITTER, SHIFT_JITTER, 2)
        out.append(_jittered(base, size, float(sx), float(sy)))
    return out


def near_miss_windows(
    box_xyxy: Sequence[float] | np.ndarray,
    all_boxes: np.ndarray,
    n: int,
    rng: np.random.Generator,
    attempts: int = 20,
) -> list[Window]:
    """``n`` windows on or around the sign whose box matches no sign (IoU < NEAR_MISS_IOU with every box),
    of the kinds in :data:`NEAR_MISS_KINDS`."""
    base = sign_window(box_xyxy)
    boxes = np.asarray(all_boxes, dtype=np.float64).reshape(-1, 4)
    odds = np.array([k.odds for k in NEAR_MISS_KINDS])
    out: list[Window] = []
    for _ in range(n * attempts):
        if len(out) == n:
            break
        kind = NEAR_MISS_KINDS[int(rng.choice(len(NEAR_MISS_KINDS), p=odds / odds.sum()))]
        size, shift = float(rng.uniform(*kind.size)), rng.uniform(*kind.shift, 2)
        if kind.either_side:
            shift = shift * rng.choice([-1, 1], 2)
        window = _jittered(base, size, float(shift[0]), float(shift[1]))
        if len(boxes) and iou_matrix(window_box(window)[None], boxes).max() >= NEAR_MISS_IOU:
            continue
        out.append(window)
    return out


def background_windows(
    shape_hw: tuple[int, int],
    all_boxes: np.ndarray,
    n: int,
    rng: np.random.Generator,
    min_side_px: float = 20.0,
    max_side_px: float = 260.0,
    attempts: int = 20,
) -> list[Window]:
    """``n`` square windows (side log-uniform) inside the image, none touching a box."""
    height, width = shape_hw
    boxes = np.asarray(all_boxes, dtype=np.float64).reshape(-1, 4)
    top = min(max_side_px, height, width)
    out: list[Window] = []
    if top < min_side_px:
        return out
    for _ in range(n * attempts):
        if len(out) == n:
            break
        side = float(np.exp(rng.uniform(np.log(min_side_px), np.log(top))))
        x1, y1 = float(rng.uniform(0, width - side)), float(rng.uniform(0, height - side))
        touches = (
            (boxes[:, 0] < x1 + side) & (boxes[:, 2] > x1) & (boxes[:, 1] < y1 + side) & (boxes[:, 3] > y1)
        )
        if touches.any():
            continue
        out.append((x1, y1, x1 + side, y1 + side))
    return out


def image_windows(
    rgb: np.ndarray,
    boxes_xyxy: np.ndarray,
    labels: Sequence[str],
    rng: np.random.Generator,
    source: str,
    per_box: int = 3,
    near_misses: int = 1,
    backgrounds: int = 2,
    canvas_px: int = PATCH_PX,
) -> ExampleSet:
    """Windows of one image with every sign on it boxed: ``per_box`` positives of each box's label,
    ``near_misses`` per box and ``backgrounds`` per image as background, cut as ``canvas_px`` canvases
    (:func:`~geosigns.detect.crops.crop_canvas`)."""
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    windows: list[Window] = []
    names: list[str] = []
    for box, label in zip(boxes, labels, strict=True):
        found = box_windows(box, per_box, rng)
        windows += found
        names += [str(label)] * len(found)
        misses = near_miss_windows(box, boxes, near_misses, rng)
        windows += misses
        names += [BACKGROUND] * len(misses)
    plain = background_windows(rgb.shape[:2], boxes, backgrounds, rng)
    windows += plain
    names += [BACKGROUND] * len(plain)
    if not windows:
        return ExampleSet.empty()
    patches = np.stack([crop_canvas(rgb, w, canvas_px) for w in windows])
    sources = [f"{source}:{w[0]:.0f},{w[1]:.0f},{w[2] - w[0]:.0f}" for w in windows]
    return ExampleSet(patches, np.array(names, object), np.array(sources, object))
