"""Scoring boxes against ground truth (VOC matching, AP, best-F1 thresholds).

Shared by training (per-class thresholds t_c) and every benchmark, so that both score the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from geosigns.detect.boxes import Boxes, iou_matrix

MATCH_IOU = 0.5


@dataclass(frozen=True)
class Ranked:
    """One class's detections over a set of images, best first: true-positive flags and scores."""

    scores: np.ndarray
    true_positive: np.ndarray
    n_truth: int


def rank_class(
    detections: Sequence[Boxes], truths: Sequence[Boxes], code: str, iou: float = MATCH_IOU
) -> Ranked:
    """Match one class's detections to its ground truth image by image (VOC rule: highest IoU > iou,
    each truth box once, in score order)."""
    scores, flags = [], []
    n_truth = 0
    for det, truth in zip(detections, truths, strict=True):
        d = det.take(np.flatnonzero(det.labels == code))
        t = truth.take(np.flatnonzero(truth.labels == code))
        n_truth += len(t)
        order = np.argsort(-d.scores, kind="stable")
        d = d.take(order)
        used = np.zeros(len(t), dtype=bool)
        overlaps = iou_matrix(d.xyxy, t.xyxy) if len(t) else np.zeros((len(d), 0))
        for k in range(len(d)):
            hit = False
            if len(t):
                best = int(np.argmax(overlaps[k]))
                if overlaps[k, best] > iou and not used[best]:
                    used[best] = hit = True
            flags.append(hit)
            scores.append(d.scores[k])
    s = np.asarray(scores, dtype=np.float64)
    f = np.asarray(flags, dtype=bool)
    order = np.argsort(-s, kind="stable")
    return Ranked(s[order], f[order], n_truth)


def precision_recall(ranked: Ranked) -> tuple[np.ndarray, np.ndarray]:
    tp = np.cumsum(ranked.true_positive)
    precision = tp / np.arange(1, len(tp) + 1)
    recall = tp / max(ranked.n_truth, 1)
    return precision, recall


def average_precision(ranked: Ranked) -> float:
    """Area under the interpolated precision–recall curve (VOC 2010+ all-point rule); NaN without truth."""
    if ranked.n_truth == 0:
        return float("nan")
    if len(ranked.scores) == 0:
        return 0.0
    precision, recall = precision_recall(ranked)
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    steps = np.diff(np.concatenate([[0.0], recall]))
    return float(np.sum(steps * envelope))


def best_f1_threshold(ranked: Ranked) -> tuple[float, float]:
    """(t_c, F1): the score cut with the best F1 (paper §VI-C); +inf when nothing is ever right."""
    if len(ranked.scores) == 0 or not ranked.true_positive.any():
        return float("inf"), 0.0
    precision, recall = precision_recall(ranked)
    f1 = np.where(precision + recall > 0, 2 * precision * recall / (precision + recall + 1e-12), 0.0)
    # Only the last of tied scores is a reachable cut.
    last_of_tie = np.append(ranked.scores[1:] != ranked.scores[:-1], True)
    f1 = np.where(last_of_tie, f1, -1.0)
    best = int(np.argmax(f1))
    return float(ranked.scores[best]), float(f1[best])
