"""Scoring boxes against ground truth (VOC matching, AP, best-F1 thresholds).

Shared by training (per-class thresholds t_c) and every benchmark, so that both score the same way.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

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


def _last_of_tie(scores: np.ndarray) -> np.ndarray:
    """The last box of each run of equal scores (best first): the only reachable cuts, since no
    threshold keeps one tied box without the others."""
    return np.append(scores[1:] != scores[:-1], True)


def average_precision(ranked: Ranked) -> float:
    """Area under the interpolated precision–recall curve (VOC 2010+ all-point rule); NaN without truth.
    Boxes of equal score count as one step (their order of arrival would otherwise move the AP: a true
    and a false box tied at the top gave 1.0 or 0.5)."""
    if ranked.n_truth == 0:
        return float("nan")
    if len(ranked.scores) == 0:
        return 0.0
    precision, recall = precision_recall(ranked)
    ends = _last_of_tie(ranked.scores)
    precision, recall = precision[ends], recall[ends]
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    steps = np.diff(np.concatenate([[0.0], recall]))
    return float(np.sum(steps * envelope))


def final_average_precision(ranked: Ranked, t_c: float) -> float:
    """AP of the boxes at or above ``t_c`` (what ``geosigns detect`` prints): the ranked curve cut at
    t_c's recall. Boxes are matched best first, so dropping the lower ones leaves the others' matches."""
    kept = ranked.scores >= t_c
    return average_precision(Ranked(ranked.scores[kept], ranked.true_positive[kept], ranked.n_truth))


def best_f1_threshold(ranked: Ranked, beta: float = 1.0) -> tuple[float, float]:
    """(t_c, F1): the score cut with the best F1 (paper §VI-C); +inf when nothing is ever right.
    ``beta`` > 1 weighs recall beta times as much (the F-beta score; benchmarks/gtsdb10/thresholds.md)."""
    if len(ranked.scores) == 0 or not ranked.true_positive.any():
        return float("inf"), 0.0
    precision, recall = precision_recall(ranked)
    b2 = beta * beta
    f1 = np.where(
        precision + recall > 0, (1 + b2) * precision * recall / (b2 * precision + recall + 1e-12), 0.0
    )
    f1 = np.where(_last_of_tie(ranked.scores), f1, -1.0)
    best = int(np.argmax(f1))
    return float(ranked.scores[best]), float(f1[best])


def truth_boxes(items: Sequence[tuple[Sequence[float], str]]) -> Boxes:
    """True boxes (score 1) from ``(xyxy, code)`` pairs."""
    if not items:
        return Boxes.empty()
    return Boxes(
        np.array([b for b, _ in items], dtype=np.float64).reshape(-1, 4),
        np.ones(len(items)),
        np.array([c for _, c in items], dtype=object),
    )


def score_detections(
    detections: Sequence[Boxes],
    truths: Sequence[Boxes],
    codes: Sequence[str],
    thresholds: Mapping[str, float],
) -> dict[str, Any]:
    """AP per class (IoU > 0.5) and their mean over the classes with truth, with precision, recall and
    false positives per image at the thresholds t_c (a class without a threshold keeps no box)."""
    per_class: dict[str, Any] = {}
    for code in codes:
        ranked = rank_class(detections, truths, code)
        if ranked.n_truth == 0:
            continue
        kept = ranked.scores >= thresholds.get(code, np.inf)
        tp = int(ranked.true_positive[kept].sum())
        n_det = int(kept.sum())
        per_class[code] = {
            "ap": round(average_precision(ranked), 4),
            "n_truth": ranked.n_truth,
            "precision": round(tp / n_det, 4) if n_det else float("nan"),
            "recall": round(tp / ranked.n_truth, 4),
            "false_positives": n_det - tp,
        }
    aps = [v["ap"] for v in per_class.values()]
    tp_all = sum(v["recall"] * v["n_truth"] for v in per_class.values())
    n_truth = sum(v["n_truth"] for v in per_class.values())
    fp_all = all_false_positives(detections, truths, thresholds)  # classes without truth here too
    return {
        "map": round(float(np.mean(aps)), 4) if aps else float("nan"),
        "recall": round(tp_all / n_truth, 4) if n_truth else float("nan"),
        "precision": round(tp_all / (tp_all + fp_all), 4) if tp_all + fp_all else float("nan"),
        "false_positives_per_image": round(fp_all / len(truths), 3) if len(truths) else float("nan"),
        "n_images": len(truths),
        "per_class": per_class,
    }


def all_false_positives(
    detections: Sequence[Boxes], truths: Sequence[Boxes], thresholds: Mapping[str, float]
) -> int:
    """Boxes of any class at or above its t_c that match no true box of that class (IoU > 0.5)."""
    n = 0
    for det, truth in zip(detections, truths, strict=True):
        t_c = np.array([thresholds.get(c, np.inf) for c in det.labels])
        kept = det.take(np.flatnonzero(det.scores >= t_c))
        for code in np.unique(kept.labels):
            n += int((~rank_class([kept], [truth], str(code)).true_positive).sum())
    return n


@dataclass(frozen=True)
class BoxFit:
    """How well boxes fit the true boxes they match (same class, best IoU > 0.3): what localization's
    distance from box size depends on."""

    n_matched: int
    mean_iou: float
    log_side_ratio: np.ndarray  # log(true side / detected side), (n_matched, 2) for width and height
    labels: np.ndarray  # (n_matched,) the matched boxes' classes


def _sides(xyxy: np.ndarray) -> np.ndarray:
    return np.maximum(xyxy[:, 2:] - xyxy[:, :2], 1e-6)


def box_fit(detections: Sequence[Boxes], truths: Sequence[Boxes], iou: float = 0.3) -> BoxFit:
    """Each true box's fit to the best-scored box of its class that matches it, as AP matches (best
    first, each true box once): a duplicate box on one sign is not a second fit."""
    ious, ratios, labels = [], [], []
    for det, truth in zip(detections, truths, strict=True):
        if len(det) == 0 or len(truth) == 0:
            continue
        det = det.take(np.argsort(-det.scores, kind="stable"))
        overlaps = iou_matrix(det.xyxy, truth.xyxy)
        overlaps[det.labels[:, None] != truth.labels[None, :]] = 0.0
        used = np.zeros(len(truth), dtype=bool)
        hit = np.zeros(len(det), dtype=bool)
        best = overlaps.argmax(axis=1)
        for k in range(len(det)):
            if overlaps[k, best[k]] > iou and not used[best[k]]:
                used[best[k]] = hit[k] = True
        ious.append(overlaps[np.arange(len(det)), best][hit])
        ratios.append(np.log(_sides(truth.xyxy[best[hit]]) / _sides(det.xyxy[hit])))
        labels.append(det.labels[hit])
    all_ious = np.concatenate(ious) if ious else np.zeros(0)
    if not len(all_ious):  # no image, or no box matched: nothing to average
        return BoxFit(0, float("nan"), np.zeros((0, 2)), np.zeros(0, dtype=object))
    return BoxFit(len(all_ious), float(all_ious.mean()), np.concatenate(ratios), np.concatenate(labels))


def height_error(
    detections: Sequence[Boxes], truths: Sequence[Boxes], thresholds: Mapping[str, float], iou: float = 0.5
) -> dict[str, float | int | None]:
    """log(detected / true height) of the boxes at or above their class's t_c that match a true box of their
    class (IoU > ``iou``, as AP matches): count, mean (bias), standard deviation (spread), root mean square.
    A box's height is its sign's distance."""
    kept = [
        d.take(np.flatnonzero(d.scores >= np.array([thresholds.get(str(c), np.inf) for c in d.labels])))
        for d in detections
    ]
    ratios = -box_fit(kept, truths, iou).log_side_ratio[:, 1]
    if len(ratios) == 0:
        return {"boxes": 0, "bias": None, "spread": None, "rms": None}
    return {
        "boxes": len(ratios),
        "bias": round(float(ratios.mean()), 4),
        "spread": round(float(ratios.std()), 4),
        "rms": round(float(np.sqrt((ratios**2).mean())), 4),
    }


def boxes_to_json(boxes: Boxes) -> dict[str, list[Any]]:
    return {"xyxy": boxes.xyxy.tolist(), "scores": boxes.scores.tolist(), "labels": boxes.labels.tolist()}


def boxes_from_json(data: Mapping[str, list[Any]]) -> Boxes:
    return Boxes(
        np.array(data["xyxy"], dtype=np.float64).reshape(-1, 4),
        np.array(data["scores"], dtype=np.float64),
        np.array(data["labels"], dtype=object),
    )


def fmt(value: float | None, digits: int = 3) -> str:
    """A score for a markdown table: fixed digits, an en dash for a missing one."""
    return "–" if value is None else f"{value:.{digits}f}"
