"""From probability maps to sign boxes (paper §III-E); scoring them against truth is geosigns.evaluate.

Each output position above t_min is a candidate box: the 32×32 window scaled back to the original image and
shrunk to the sign inside it (``SIGN_FRACTION`` of the window, the crop convention of the feature network).
Then: non-maximum suppression per class, the parts bonus (a sign whose pictogram contains another class's
sign gains b'_s · 0.2 / P for every part found with IoU > 0.2), optionally the parts suppression (ours,
below; a model stores whether its validation chose it), a global non-maximum suppression (the paper's IoU
0.5; a model may store its own, tuned on validation), and finally the per-class thresholds t_c (chosen by
best F1 on validation images, stored in the model).

Parts suppression: the pictogram of a composite sign *is* a smaller sign of its part class (the pedestrians
of 240 are 239, its bicycle is 237), and a detector that knows the part finds it there too, in a box of
about 0.6× the sign's size whose IoU with the sign's box (≈ 0.35) is below any sensible global NMS overlap.
So a box of a part class lying mostly (PART_INSIDE) inside a box of a class that lists it as a part, and
scoring no higher, is dropped: it is that sign's pictogram, not a sign of its own. A part scoring higher
than its container is kept (a real 237 beside a weak 240 false box).

Box fitting (ours; a model stores what its validation chose): a window's box is square and can only take
the pyramid's sizes (steps of 1.3) and the stride's positions, so a kept box may be up to ±14 % off the
sign's size — and localization turns box size into distance. **Box voting** (Gidaris & Komodakis 2015)
makes each kept box the score-weighted mean, in centre and log side, of the candidates of its class that
overlap it by at least ``VOTE_IOU`` (its own and the neighbouring scale's windows on the same sign); the
**sign's aspect** (catalogue width / height, a 600 × 450 plate) narrows the square box's shorter side;
and a **scale per class** (the median true / detected side of that class on validation) takes out what
the windows' crop convention leaves as a bias.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from geosigns.detect.fcn import ScaleMap
from geosigns.detect.features import PATCH_PX, SIGN_FRACTION, STRIDE_PX

PART_IOU = 0.2
PART_BONUS = 0.2
PART_INSIDE = 0.8
"""A part box lies inside its sign's box when this fraction of its area does."""
VOTE_IOU = 0.4
"""Candidates that vote on a kept box overlap it by at least this: the windows one pyramid step larger or
smaller on the same centre overlap by 1 / 1.3² = 0.59, two steps by 0.35."""


@dataclass(frozen=True)
class Boxes:
    """Boxes of one image: ``xyxy`` (N, 4) original-image pixels, ``scores`` (N,), ``labels`` (N,) codes."""

    xyxy: np.ndarray
    scores: np.ndarray
    labels: np.ndarray

    @classmethod
    def empty(cls) -> Boxes:
        return cls(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=object))

    def __len__(self) -> int:
        return len(self.scores)

    def take(self, index: np.ndarray) -> Boxes:
        return Boxes(self.xyxy[index], self.scores[index], self.labels[index])


def candidates(maps: Sequence[ScaleMap], class_codes: Mapping[int, str], t_min: float) -> Boxes:
    """All windows whose probability for a sign class (map channel → code) is at least t_min."""
    xyxy, scores, labels = [], [], []
    for smap in maps:
        for channel, code in class_codes.items():
            rows, cols = np.nonzero(smap.values[channel] >= t_min)
            if len(rows) == 0:
                continue
            side_x, side_y = PATCH_PX / smap.scale_x, PATCH_PX / smap.scale_y
            cx = (cols * STRIDE_PX) / smap.scale_x + side_x / 2
            cy = (rows * STRIDE_PX) / smap.scale_y + side_y / 2
            half_x, half_y = SIGN_FRACTION * side_x / 2, SIGN_FRACTION * side_y / 2
            xyxy.append(np.stack([cx - half_x, cy - half_y, cx + half_x, cy + half_y], axis=1))
            scores.append(smap.values[channel, rows, cols])
            labels.append(np.full(len(rows), code, dtype=object))
    if not xyxy:
        return Boxes.empty()
    return Boxes(np.concatenate(xyxy), np.concatenate(scores).astype(np.float64), np.concatenate(labels))


def _intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M): the area shared by each box in a (N, 4) and each box in b (M, 4)."""
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    return np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)


def _area(boxes: np.ndarray) -> np.ndarray:
    return (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection over union of every box in a (N, 4) with every box in b (M, 4)."""
    inter = _intersection(a, b)
    area_a, area_b = _area(a), _area(b)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def nms(boxes: Boxes, iou: float) -> Boxes:
    """Greedy non-maximum suppression: keep the best box, drop those overlapping it with IoU > iou."""
    if len(boxes) == 0:
        return boxes
    xywh = np.column_stack([boxes.xyxy[:, :2], boxes.xyxy[:, 2:] - boxes.xyxy[:, :2]])
    keep = cv2.dnn.NMSBoxes(xywh.tolist(), boxes.scores.tolist(), 0.0, iou)
    return boxes.take(np.sort(np.asarray(keep, dtype=np.int64).reshape(-1)))


def nms_per_class(boxes: Boxes, iou: float) -> Boxes:
    kept = [nms(boxes.take(np.flatnonzero(boxes.labels == code)), iou) for code in np.unique(boxes.labels)]
    return _concat(kept)


def add_part_bonus(boxes: Boxes, parts: Mapping[str, Sequence[str]]) -> Boxes:
    """Raise each box's score by b'_s · 0.2 / P for each of its P parts found (best part box, IoU > 0.2)."""
    if len(boxes) == 0:
        return boxes
    scores = boxes.scores.copy()
    overlaps = iou_matrix(boxes.xyxy, boxes.xyxy)
    for i, code in enumerate(boxes.labels):
        own_parts = parts.get(code, ())
        for part in own_parts:
            found = (boxes.labels == part) & (overlaps[i] > PART_IOU)
            if found.any():
                scores[i] += boxes.scores[found].max() * PART_BONUS / len(own_parts)
    return Boxes(boxes.xyxy, scores, boxes.labels)


def inside_fraction(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M): the fraction of the area of each box in a (N, 4) that lies inside each box in b (M, 4)."""
    inter, area = _intersection(a, b), _area(a)
    return np.where(area[:, None] > 0, inter / np.where(area > 0, area, 1)[:, None], 0.0)


def suppress_parts(boxes: Boxes, parts: Mapping[str, Sequence[str]]) -> Boxes:
    """Drop the boxes of part classes lying inside a box of their sign that scores at least as high."""
    if len(boxes) < 2 or not any(parts.values()):
        return boxes
    inside = inside_fraction(boxes.xyxy, boxes.xyxy) > PART_INSIDE
    np.fill_diagonal(inside, False)
    drop = np.zeros(len(boxes), dtype=bool)
    for j, code in enumerate(boxes.labels):
        own_parts = parts.get(code, ())
        if not own_parts:
            continue
        is_part = np.isin(boxes.labels, list(own_parts))
        drop |= inside[:, j] & is_part & (boxes.scores <= boxes.scores[j])
    return boxes.take(np.flatnonzero(~drop))


def vote_boxes(kept: Boxes, candidate_boxes: Boxes, iou: float = VOTE_IOU) -> Boxes:
    """Each kept box as the score-weighted mean (centre, log side) of its class's candidates overlapping it
    by at least ``iou``; scores and labels stay."""
    if len(kept) == 0 or len(candidate_boxes) == 0:
        return kept
    overlaps = iou_matrix(kept.xyxy, candidate_boxes.xyxy)
    centres = (candidate_boxes.xyxy[:, :2] + candidate_boxes.xyxy[:, 2:]) / 2
    log_sides = np.log(np.maximum(candidate_boxes.xyxy[:, 2:] - candidate_boxes.xyxy[:, :2], 1e-6))
    xyxy = kept.xyxy.copy()
    for i, code in enumerate(kept.labels):
        voters = np.flatnonzero((candidate_boxes.labels == code) & (overlaps[i] >= iou))
        if len(voters) == 0:  # a box that is not one of the candidates (a caller's own)
            continue
        w = candidate_boxes.scores[voters] / candidate_boxes.scores[voters].sum()
        centre, side = w @ centres[voters], np.exp(w @ log_sides[voters])
        xyxy[i] = np.concatenate([centre - side / 2, centre + side / 2])
    return Boxes(xyxy, kept.scores, kept.labels)


def _resized(boxes: Boxes, sides: np.ndarray) -> Boxes:
    """The boxes with new (N, 2) width and height about their centres."""
    centre = (boxes.xyxy[:, :2] + boxes.xyxy[:, 2:]) / 2
    return Boxes(np.concatenate([centre - sides / 2, centre + sides / 2], axis=1), boxes.scores, boxes.labels)


def _per_box(boxes: Boxes, values: Mapping[str, float]) -> np.ndarray:
    return np.array([values.get(str(code), 1.0) for code in boxes.labels], dtype=np.float64)


def shape_boxes(boxes: Boxes, aspects: Mapping[str, float]) -> Boxes:
    """Each box of a class with an aspect (width / height) other than 1 keeps its longer side and takes
    the sign's aspect for the other, about its centre."""
    if not aspects or len(boxes) == 0:
        return boxes
    aspect = _per_box(boxes, aspects)
    side = (boxes.xyxy[:, 2:] - boxes.xyxy[:, :2]).max(axis=1)
    return _resized(
        boxes, np.column_stack([np.minimum(side, side * aspect), np.minimum(side, side / aspect)])
    )


def scale_boxes(boxes: Boxes, scales: Mapping[str, float]) -> Boxes:
    """Each box scaled about its centre by its class's factor (classes not listed: 1)."""
    if not scales or len(boxes) == 0:
        return boxes
    return _resized(boxes, (boxes.xyxy[:, 2:] - boxes.xyxy[:, :2]) * _per_box(boxes, scales)[:, None])


def select_boxes(
    candidate_boxes: Boxes,
    parts: Mapping[str, Sequence[str]],
    class_nms_iou: float,
    nms_iou: float,
    thresholds: Mapping[str, float] | None = None,
    part_suppression: bool = False,
    part_bonus: bool = True,
    box_voting: bool = False,
    box_aspects: Mapping[str, float] | None = None,
    box_scales: Mapping[str, float] | None = None,
) -> Boxes:
    """Per-class NMS, [parts bonus,] [parts suppression,] global NMS, [box voting, aspects, scales,] then
    (if given) the thresholds t_c."""
    boxes = nms_per_class(candidate_boxes, class_nms_iou)
    if part_bonus:
        boxes = add_part_bonus(boxes, parts)
    if part_suppression:
        boxes = suppress_parts(boxes, parts)
    boxes = nms(boxes, nms_iou)
    if box_voting:
        boxes = vote_boxes(boxes, candidate_boxes)
    boxes = scale_boxes(shape_boxes(boxes, box_aspects or {}), box_scales or {})
    if thresholds is not None and len(boxes):
        t_c = np.array([thresholds.get(code, np.inf) for code in boxes.labels])
        boxes = boxes.take(np.flatnonzero(boxes.scores >= t_c))
    order = np.argsort(-boxes.scores, kind="stable")
    return boxes.take(order)


def _concat(parts: Sequence[Boxes]) -> Boxes:
    parts = [p for p in parts if len(p)]
    if not parts:
        return Boxes.empty()
    return Boxes(
        np.concatenate([p.xyxy for p in parts]),
        np.concatenate([p.scores for p in parts]),
        np.concatenate([p.labels for p in parts]),
    )
