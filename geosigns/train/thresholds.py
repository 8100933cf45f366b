"""Per-class thresholds t_c by F1 (paper §VI-C): on a validation split, or on held-out examples.

With validation images (frames with true boxes, never trained on), t_c starts from the score cut with the
best F1 of the class's boxes there (:func:`geosigns.evaluate.detection.best_f1_threshold`), shrunk toward
the best-F1 cut of all classes' boxes pooled: ``w t_class + (1 - w) t_pooled`` with ``w = n / (n +
SHRINK_BOXES)`` for a class with ``n`` validation boxes (``shrink_boxes=0``: the paper's best F1 per
class). Without a separate split, a fraction of the training examples and negatives is held out, a
detector is fitted on the rest, and t_c is the best-F1 cut of the held-out patches' class probabilities
(a patch of class c is a true positive, every other held-out patch a false one; the paper's rule).

Where validation has sign-free frames (a source without any true box), t_c may then rise above that
cut until they keep at most ``FALSE_BOX_BUDGET`` false boxes per frame, all classes together
(:func:`cap_false_boxes`).

Fallback: a class with no truth in the split, or never scored correctly there, would get t_c = inf and
never be reported. With shrinkage it gets the pooled cut (the rule at ``n = 0``: its boxes are in the
pool, as false ones); otherwise the median of the other classes' tuned thresholds, or ``default`` when no
class could be tuned. Its ``source`` says so.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import PurePosixPath
from typing import Any

import numpy as np

from geosigns.detect.boxes import Boxes
from geosigns.detect.model import DetectorModel
from geosigns.evaluate.detection import (
    BoxFit,
    Ranked,
    average_precision,
    best_f1_threshold,
    box_fit,
    fmt,
    rank_class,
)
from geosigns.evaluate.labelled import LabelledImage

log = logging.getLogger(__name__)

FALLBACK_MEDIAN = "fallback: median of the tuned classes"
FALLBACK_POOLED = "fallback: the pooled cut"
FALLBACK_DEFAULT = "fallback: default (no class could be tuned)"
RAISED = ", raised for the false-box budget"


@dataclass(frozen=True)
class Thresholds:
    """t_c per class, the F1 it reached on the split (NaN for a fallback) and where it came from."""

    values: dict[str, float]
    f1: dict[str, float]
    source: dict[str, str]
    ap: dict[str, float]
    """AP per class on the split (NaN without truth there)."""

    @property
    def mean_ap(self) -> float:
        """Mean AP over the classes with truth in the split (NaN when none has)."""
        return _finite_mean(self.ap.values())

    def warn_fallbacks(self) -> None:
        """One warning naming the classes whose t_c is a fallback (no truth or too few examples to tune
        it): said where the user sees it, once for the model written, not per tuning tried."""
        untuned = {c: s for c, s in self.source.items() if s.startswith("fallback")}
        if untuned:
            log.warning(
                "t_c not tuned for %d class(es), a fallback instead (give them validation boxes or more "
                "examples): %s",
                len(untuned),
                "; ".join(f"{c} {self.values[c]:.3f} ({s})" for c, s in untuned.items()),
            )

    @staticmethod
    def table(record: Mapping[str, Mapping[str, Any]]) -> list[str]:
        """Markdown rows of a :meth:`record` (as a model file or report stores it)."""
        lines = ["| class | t_c | F1 | AP | source |", "|---|---|---|---|---|"]
        for code, t in record.items():
            lines.append(f"| {code} | {fmt(t['t_c'])} | {fmt(t['f1'])} | {fmt(t['ap'])} | {t['source']} |")
        return lines

    def record(self) -> dict[str, Any]:
        """For a model's provenance: per class t_c, F1 and source."""
        return {
            code: {
                "t_c": round(self.values[code], 4),
                "f1": None if not np.isfinite(self.f1[code]) else round(self.f1[code], 4),
                "ap": None if not np.isfinite(self.ap[code]) else round(self.ap[code], 4),
                "source": self.source[code],
            }
            for code in self.values
        }


SHRINK_BOXES = 20.0
"""Validation boxes at which a class's own best-F1 cut weighs as much as the pooled one. Best F1 over the
7-40 validation boxes a class has is noise between neighbouring cuts, and it fell on high ones (GTSDB-10:
recall 0.41-0.63 at t_c for four classes; an outside run measured the final boxes' mAP at 0.754 against
0.851 over all candidates); the pooled cut rests on every class's boxes. 10 and 30 score alike
(``benchmarks/gtsdb10/thresholds.md``)."""


def pooled_ranking(ranked: Mapping[str, Ranked]) -> Ranked:
    """All classes' ranked detections as one ranking (each detection keeps its own class's match)."""
    scores = np.concatenate([np.zeros(0), *(r.scores for r in ranked.values())])
    hits = np.concatenate([np.zeros(0, dtype=bool), *(r.true_positive for r in ranked.values())])
    order = np.argsort(-scores, kind="stable")
    return Ranked(scores[order], hits[order], sum(r.n_truth for r in ranked.values()))


def f1_at(r: Ranked, t: float) -> float:
    """F1 of one class's ranked detections cut at ``t``."""
    kept = r.scores >= t
    tp = int(r.true_positive[kept].sum())
    n = int(kept.sum())
    return 2 * tp / (n + r.n_truth) if n + r.n_truth else 0.0


def thresholds_from_ranked(
    ranked: Mapping[str, Ranked],
    tuned_on: str,
    default: float,
    shrink_boxes: float = 0.0,
    beta: float = 1.0,
) -> Thresholds:
    """Best-F1 t_c per class from each class's ranked detections, shrunk toward the pooled best-F1 cut
    by ``shrink_boxes`` (0: none); the fallback (module docstring) for the rest. ``beta``: best F-beta
    instead (2 for the shipped and the GTSDB-10 models: benchmarks/gtsdb10/thresholds.md,
    benchmarks/default_model/final_boxes.md). The record keeps each class's F1 at its t_c, whatever
    ``beta``."""
    pooled, _ = best_f1_threshold(pooled_ranking(ranked), beta) if shrink_boxes > 0 else (np.inf, 0.0)
    values: dict[str, float] = {}
    f1: dict[str, float] = {}
    source: dict[str, str] = {}
    ap: dict[str, float] = {}
    missing: dict[str, str] = {}
    for code, r in ranked.items():
        ap[code] = average_precision(r)
        if r.n_truth == 0:
            missing[code] = "no truth"
            continue
        t, _ = best_f1_threshold(r, beta)
        if not np.isfinite(t):
            missing[code] = "never scored correctly"
            continue
        source[code] = tuned_on
        if np.isfinite(pooled):
            w = r.n_truth / (r.n_truth + shrink_boxes)
            t = w * t + (1.0 - w) * float(pooled)
            source[code] = f"{tuned_on} (shrunk to the pooled cut, {shrink_boxes:g} boxes)"
            best_true = float(r.scores[r.true_positive].max())
            if t > best_true:  # a pooled cut the parts bonus lifted above 1: the class would never be found
                t = best_true
                source[code] += ", kept at its best true box"
        values[code], f1[code] = t, f1_at(r, t)
    if np.isfinite(pooled):
        fallback, rule = float(pooled), FALLBACK_POOLED
    elif values:
        fallback, rule = float(np.median(list(values.values()))), FALLBACK_MEDIAN
    else:
        fallback, rule = default, FALLBACK_DEFAULT
    for code, why in missing.items():
        values[code], f1[code] = fallback, float("nan")
        source[code] = f"{rule} ({why})"
        log.info("%s: %s on the %s; t_c = %.3f (%s)", code, why, tuned_on, fallback, source[code])
    order = list(ranked)
    return Thresholds(
        {c: values[c] for c in order}, {c: f1[c] for c in order}, {c: source[c] for c in order}, ap
    )


def tune_on_detections(
    detections: Sequence[Boxes],
    truths: Sequence[Boxes],
    codes: Sequence[str],
    default: float = 0.5,
    shrink_boxes: float = SHRINK_BOXES,
    beta: float = 1.0,
) -> Thresholds:
    """t_c per class by the best F1 (F-``beta``) of its boxes on validation images (VOC matching, IoU >
    0.5), shrunk toward the pooled cut (:func:`thresholds_from_ranked`)."""
    ranked = {code: rank_class(detections, truths, code) for code in codes}
    return thresholds_from_ranked(ranked, "validation", default, shrink_boxes, beta)


def mean_average_precision(
    detections: Sequence[Boxes], truths: Sequence[Boxes], codes: Sequence[str]
) -> float:
    """Mean AP over the classes with truth (NaN when none has), as :attr:`Thresholds.mean_ap` of
    :func:`tune_on_detections` but without choosing t_c: what the box rules are chosen by."""
    return _finite_mean(average_precision(rank_class(detections, truths, code)) for code in codes)


def _finite_mean(values: Iterable[float]) -> float:
    """The mean of the finite values (an AP is NaN for a class without truth); NaN when none is."""
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


FALSE_BOX_BUDGET = 0.05
"""False boxes per sign-free validation frame that t_c may leave, all classes together. Best F1
prices a false box like a missed sign of its own class, one class at a time; a ride is mostly frames
without a cyclist sign, so ten classes each keeping one or two false boxes on them add up to more false
boxes than signs. Half of the 0.1 per frame a mapper can review (#14), for the unseen frames' spread."""


def cap_false_boxes(
    thresholds: Thresholds,
    detections: Sequence[Boxes],
    truths: Sequence[Boxes],
    budget_per_frame: float = FALSE_BOX_BUDGET,
    sign_free: Sequence[int] | None = None,
) -> Thresholds:
    """Raise t_c until the boxes at or above it on the sign-free frames (indices ``sign_free``; default:
    every frame without a true box) number at most ``budget_per_frame`` per such frame: each step drops
    the lowest such box of the class whose F1 on the whole split falls least for it (a class that gains
    nothing from its last false boxes gives them up first). Unchanged without sign-free frames."""
    free = [i for i, t in enumerate(truths) if len(t) == 0] if sign_free is None else list(sign_free)
    if not free:
        return thresholds
    allowed = int(np.floor(budget_per_frame * len(free) + 1e-9))
    codes = list(thresholds.values)
    ranked = {code: rank_class(detections, truths, code) for code in codes}
    free_scores = {
        code: np.sort(
            np.concatenate(
                [detections[i].scores[detections[i].labels == code] for i in free] or [np.zeros(0)]
            )
        )
        for code in codes
    }
    values = dict(thresholds.values)
    raised: set[str] = set()

    def over(code: str, t: float) -> int:
        return int((free_scores[code] >= t).sum())

    while sum(over(c, values[c]) for c in codes) > allowed:
        steps = {}
        for code in codes:
            above = free_scores[code][free_scores[code] >= values[code]]
            if len(above):
                t = float(np.nextafter(above[0], np.inf))
                steps[code] = (f1_at(ranked[code], values[code]) - f1_at(ranked[code], t), t)
        code = min(steps, key=lambda c: (steps[c][0], -values[c]))
        values[code] = steps[code][1]
        raised.add(code)
    if raised:
        log.info(
            "t_c raised for %s: at most %d false boxes on the %d sign-free validation frames",
            ", ".join(sorted(raised)),
            allowed,
            len(free),
        )
    return Thresholds(
        values,
        {c: f1_at(ranked[c], values[c]) if c in raised else thresholds.f1[c] for c in codes},
        {c: thresholds.source[c] + (RAISED if c in raised else "") for c in codes},
        thresholds.ap,
    )


def rank_patches(probabilities: np.ndarray, labels: np.ndarray, column: int, code: str) -> Ranked:
    """Held-out patches ranked by one class's probability; a patch labelled ``code`` is a true positive."""
    scores = probabilities[:, column].astype(np.float64)
    order = np.argsort(-scores, kind="stable")
    hits = np.asarray(labels, dtype=object)[order] == code
    return Ranked(scores[order], hits.astype(bool), int(hits.sum()))


def tune_on_patches(
    probabilities: np.ndarray,
    labels: np.ndarray,
    classes: Sequence[str],
    codes: Sequence[str],
    default: float = 0.5,
) -> Thresholds:
    """t_c per class by the best F1 on held-out example patches: ``probabilities`` (N, C) over the
    model's ``classes``, ``labels`` (N,) the patches' true labels."""
    column = {c: i for i, c in enumerate(classes)}
    ranked = {
        code: (
            rank_patches(probabilities, labels, column[code], code)
            if code in column
            else Ranked(np.zeros(0), np.zeros(0, bool), 0)
        )
        for code in codes
    }
    return thresholds_from_ranked(ranked, "held-out examples", default)


def holdout_split(
    labels: np.ndarray, fraction: float, seed: int, groups: np.ndarray | None = None
) -> np.ndarray:
    """A boolean mask of rows to hold out: ``fraction`` of every label's rows (at least one when the
    label has two or more rows, none when it has one: a single example must stay in training).

    ``groups`` (one per row, e.g. the row an augmented view was made from): rows of one group go out
    together, so that the views of a held-out example never train the model it is held out from."""
    if not 0 < fraction < 1:
        raise ValueError(f"the held-out fraction must lie in (0, 1), not {fraction}")
    rng = np.random.default_rng(seed)
    labels = np.asarray(labels, dtype=object)
    groups = np.arange(len(labels)) if groups is None else np.asarray(groups)
    held = np.zeros(len(labels), dtype=bool)
    for label in sorted({str(v) for v in labels}):
        rows = labels == label
        members = list(dict.fromkeys(groups[rows].tolist()))  # in order of first row: seeded picks stay put
        if len(members) < 2:
            continue
        n = min(len(members) - 1, max(1, round(fraction * len(members))))
        chosen = [members[i] for i in rng.choice(len(members), n, replace=False)]
        held |= rows & np.isin(groups, chosen)
    return held


NMS_CHOICES = (0.5, 0.4, 0.3, 0.2)
"""Global NMS overlaps tried on validation (the paper's 0.5 first: it wins ties)."""
PART_BONUS_CHOICES: dict[str, tuple[bool, ...]] = {"off": (False,), "on": (True,), "auto": (True, False)}
"""The parts bonus choices by name: ``auto`` tries both on validation (the paper's bonus first)."""
MIN_SCALE_BOXES = 8
"""A class needs this many matched validation boxes for a box scale of its own (the median of 8 log
ratios with a spread of 0.1 is good to about ±0.04)."""


def validation_groups(validation: Sequence[LabelledImage]) -> dict[str, list[int]]:
    """Validation frames grouped by source: the folder in their name (``val/000001``,
    ``sim-404/frame_00003.jpg``), one group per folder of frames; frames named without a folder are
    one group (``.``), so that how a CSV writes its paths does not decide which frames are sign-free."""
    groups: dict[str, list[int]] = {}
    for i, image in enumerate(validation):
        groups.setdefault(str(PurePosixPath(image.name).parent), []).append(i)
    return groups


def sign_free_indices(validation: Sequence[LabelledImage]) -> list[int]:
    """The validation frames of sources (:func:`validation_groups`) without any true box: frames known
    to show no sign. A frame without a true box among frames with signs may still show one its truth
    leaves out (too small, cut by the frame's edge, turned away), so it does not count."""
    groups = validation_groups(validation).values()
    return [i for rows in groups if not any(len(validation[i].truth) for i in rows) for i in rows]


def tune_box_rules(
    model: DetectorModel,
    validation: Sequence[LabelledImage],
    default: float = 0.5,
    nms_choices: Sequence[float] = NMS_CHOICES,
    false_box_budget: float | None = FALSE_BOX_BUDGET,
    shrink_boxes: float = SHRINK_BOXES,
    bonus_choices: Sequence[bool] = PART_BONUS_CHOICES["auto"],
    beta: float = 1.0,
) -> tuple[DetectorModel, Thresholds, dict[str, Any]]:
    """The box rules — the global NMS overlap, with or without the parts bonus (among ``bonus_choices``)
    and the parts suppression (:func:`geosigns.detect.boxes.add_part_bonus`,
    :func:`~geosigns.detect.boxes.suppress_parts`) — with the best mean validation mAP over the
    validation sources (:func:`validation_groups`), then how boxes
    are fitted (:func:`tune_box_fit`), then t_c per class by best F-``beta`` on all of validation under them
    (shrunk toward the pooled cut by ``shrink_boxes``), raised where the sign-free validation frames
    (:func:`sign_free_indices`: sources without a true box) keep more than ``false_box_budget`` false
    boxes each (:func:`cap_false_boxes`; None: the F1 cut alone).

    The network runs once per image (:func:`~geosigns.evaluate.labelled.detect_candidates`); each rule
    only re-selects the boxes. A detector whose windows are sharper than the paper's forest (one
    fine-tuned on detection windows) leaves fewer, better-placed boxes per sign, and its best overlap
    need not be the paper's; but the best overlap differs between renderers (stacked plates and main
    signs want a high one, composite pictograms a low one), so each source counts once, whatever its
    size. The paper's rules (0.5, bonus, no suppression) come first and win ties."""
    from geosigns.config import DetectConfig
    from geosigns.detect.detector import select
    from geosigns.evaluate.labelled import detect_candidates

    if not bonus_choices:
        raise ValueError("bonus_choices is empty: pass (True,), (False,) or both")
    cfg = DetectConfig()
    model = model.with_net(box_voting=False, box_aspect=False, box_scales={})  # chosen below
    found = detect_candidates(model, validation, cfg)
    truths = [im.truth for im in validation]
    codes = list(model.sign_columns.values())
    groups = validation_groups(validation)
    tried: dict[str, dict[str, float]] = {}
    best: tuple[float, float, bool, bool] | None = None
    for bonus, suppression, overlap in itertools.product(bonus_choices, (False, True), nms_choices):
        rules = model.with_net(part_suppression=suppression, part_bonus=bonus)
        boxes = [select(rules, replace(cfg, nms_iou=overlap), c, False) for c in found]
        per_group = {
            name: mean_average_precision([boxes[i] for i in rows], [truths[i] for i in rows], codes)
            for name, rows in groups.items()
        }
        scored = [v for v in per_group.values() if np.isfinite(v)]
        mean = float(np.mean(scored)) if scored else float("nan")
        tried[f"nms_iou={overlap}, part_bonus={bonus}, part_suppression={suppression}"] = {
            **{k: round(v, 4) for k, v in per_group.items()},
            "mean": round(mean, 4),
        }
        if best is None or mean > best[0]:
            best = (mean, overlap, bonus, suppression)
    assert best is not None
    _, overlap, bonus, suppression = best
    tuned = model.with_net(nms_iou=overlap, part_bonus=bonus, part_suppression=suppression)
    tuned, fit = tune_box_fit(tuned, found, truths)
    boxes = [select(tuned, cfg, c, False) for c in found]
    thresholds = _t_c(boxes, validation, codes, default, false_box_budget, shrink_boxes, beta)
    log.info(
        "box rules by validation mAP %s: nms_iou %s, parts bonus %s, part suppression %s; box fit %s",
        tried,
        overlap,
        bonus,
        suppression,
        fit,
    )
    record = {
        "nms_iou": overlap,
        "part_bonus": bonus,
        "part_suppression": suppression,
        "part_bonus_choices": list(bonus_choices),
        "false_box_budget": false_box_budget,
        "shrink_boxes": shrink_boxes,
        "t_c_beta": beta,
        "map_per_rule": tried,
        **fit,
    }
    return tuned.with_net(thresholds=dict(thresholds.values)), thresholds, record


def tune_thresholds(
    model: DetectorModel,
    validation: Sequence[LabelledImage],
    default: float = 0.5,
    false_box_budget: float | None = FALSE_BOX_BUDGET,
    shrink_boxes: float = SHRINK_BOXES,
    beta: float = 1.0,
) -> tuple[DetectorModel, Thresholds, dict[str, Any]]:
    """t_c alone, under the model's own box rules, box fit and box regression: the second half of
    :func:`tune_box_rules` for a model whose rules are kept (a new t_c rule on a shipped network, or
    boxes a new regression moves); the record says how t_c was tuned."""
    from geosigns.config import DetectConfig
    from geosigns.detect.detector import refine, select
    from geosigns.evaluate.labelled import detect_candidates

    cfg = DetectConfig()
    boxes = [select(model, cfg, c, False) for c in detect_candidates(model, validation, cfg)]
    if model.box_regressor is not None:  # the final boxes, as `geosigns detect` gives them
        boxes = [refine(model, image.rgb(), b) for image, b in zip(validation, boxes, strict=True)]
    codes = list(model.sign_columns.values())
    thresholds = _t_c(boxes, validation, codes, default, false_box_budget, shrink_boxes, beta)
    record = {"false_box_budget": false_box_budget, "shrink_boxes": shrink_boxes, "t_c_beta": beta}
    return model.with_net(thresholds=dict(thresholds.values)), thresholds, record


def _t_c(
    boxes: Sequence[Boxes],
    validation: Sequence[LabelledImage],
    codes: Sequence[str],
    default: float,
    false_box_budget: float | None,
    shrink_boxes: float,
    beta: float,
) -> Thresholds:
    """t_c by best F-beta on the validation frames' boxes, then the false-box budget on their sign-free
    sources."""
    truths = [im.truth for im in validation]
    thresholds = tune_on_detections(boxes, truths, codes, default, shrink_boxes, beta)
    if false_box_budget is None:
        return thresholds
    return cap_false_boxes(thresholds, boxes, truths, false_box_budget, sign_free_indices(validation))


def tune_box_fit(
    model: DetectorModel, found: Sequence[Boxes], truths: Sequence[Boxes]
) -> tuple[DetectorModel, dict[str, Any]]:
    """Box voting and the catalogue's aspect, each on when it raises the mean IoU of the validation boxes
    with the true boxes they match; then a scale per class, the median true / detected side of its
    matched boxes (width and height pooled; classes with fewer than ``MIN_SCALE_BOXES``: all classes'
    median).

    They only move boxes, so they come after the rules chosen by mAP; the box size is what localization
    turns into a distance, and a bias of a few per cent is a bias of metres at 40 m."""
    from geosigns.config import DetectConfig
    from geosigns.detect.detector import select

    cfg = DetectConfig()
    fits: dict[tuple[bool, bool], BoxFit] = {}
    for voting, aspect in itertools.product((False, True), (False, True)):
        rules = model.with_net(box_voting=voting, box_aspect=aspect, box_scales={})
        fits[(voting, aspect)] = box_fit([select(rules, cfg, c, False) for c in found], truths)
    voting, aspect = max(fits, key=lambda k: (np.nan_to_num(fits[k].mean_iou, nan=-1.0), -sum(k)))
    chosen = fits[(voting, aspect)]
    overall = float(np.median(chosen.log_side_ratio)) if chosen.n_matched else 0.0
    scales = {}
    for code in model.sign_columns.values():
        rows = chosen.log_side_ratio[chosen.labels == code]
        log_scale = float(np.median(rows)) if len(rows) >= MIN_SCALE_BOXES else overall
        scales[code] = round(float(np.clip(np.exp(log_scale), 0.8, 1.25)), 4)
    record = {
        "box_voting": voting,
        "box_aspect": aspect,
        "box_scales": scales,
        "box_fit": {
            f"voting={v}, aspect={a}": {"matched": f.n_matched, "mean_iou": round(f.mean_iou, 4)}
            for (v, a), f in fits.items()
        },
    }
    return model.with_net(box_voting=voting, box_aspect=aspect, box_scales=scales), record
