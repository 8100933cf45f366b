"""Training the box regression (:mod:`geosigns.detect.refine`) of a built detector.

Examples are windows around true boxes, jittered as the pyramid sees a sign (:func:`geosigns.train.windows.
box_windows`: up to half a pyramid step in size, half a stride off centre), each with the offset that takes
it back to its box; ridge regression from the canvas features, its penalty chosen on frames held out (whole
frames, so that one sign's views do not sit on both sides). The network is not touched: the regression reads
the features the detector computes anyway.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from sklearn.linear_model import Ridge

from geosigns.detect.crops import crop_canvas
from geosigns.detect.model import DetectorModel
from geosigns.detect.refine import CANVAS_PX, BoxRegressor, box_windows, canvas_batch_features
from geosigns.errors import DatasetError
from geosigns.evaluate.labelled import LabelledImage
from geosigns.provenance import git_revision
from geosigns.train.windows import box_windows as jittered_windows

log = logging.getLogger(__name__)

ALPHAS = (1.0, 10.0, 100.0, 1000.0)
MIN_SIDE_PX = 12.0
"""Boxes smaller than this teach nothing: the detector's smallest box is 15 px."""


def offsets_to(boxes_xyxy: np.ndarray, windows_xyxy: np.ndarray) -> np.ndarray:
    """The offsets (N, 3) that take each window's box to its target box: log of the target's longer side
    over the window's box side, and the centre shift in window sides (the inverse of
    ``refine.apply_offsets``)."""
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    windows = np.asarray(windows_xyxy, dtype=np.float64).reshape(-1, 4)
    side = windows[:, 2] - windows[:, 0]
    own = box_windows(boxes)  # each true box's own window: its longer side at the window's fraction
    log_size = np.log((own[:, 2] - own[:, 0]) / side)
    shift = ((boxes[:, :2] + boxes[:, 2:]) / 2 - (windows[:, :2] + windows[:, 2:]) / 2) / side[:, None]
    return np.column_stack([log_size, shift])


def upright_boxes(
    boxes_xyxy: np.ndarray, labels: Sequence[str] | np.ndarray, aspects: Mapping[str, float]
) -> np.ndarray:
    """Each true box with its width replaced by its height × the class's aspect (width / height; missing: 1).

    A vertical sign turned about its post keeps its height in the image but not its width: narrower when
    turned away, and up to 1 / cos of its off-axis angle *wider* when turned toward the camera (the
    simulator's signs face the road ± 8°). A longer side read off the box's width put round signs' boxes
    up to 1.3 % high on the tours benchmark (median per class, `benchmarks/tours/box_heights-session18-
    model.md`), every sighting's distance as much too short; localization reads the height
    (:mod:`geosigns.localize.project`), so the regression learns the height."""
    xyxy = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    aspect = np.array([aspects.get(str(code), 1.0) for code in labels], dtype=np.float64)
    cx, half_w = (xyxy[:, 0] + xyxy[:, 2]) / 2, (xyxy[:, 3] - xyxy[:, 1]) / 2 * aspect
    return np.column_stack([cx - half_w, xyxy[:, 1], cx + half_w, xyxy[:, 3]])


def regression_examples(
    model: DetectorModel,
    frames: Sequence[LabelledImage],
    per_box: int,
    rng: np.random.Generator,
    canvas_px: int = CANVAS_PX,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features (N, D·g²), offsets (N, 3) and frame index (N,) of ``per_box`` jittered windows a true box;
    the offsets lead to the box's :func:`upright_boxes` (the windows jitter about the box as seen)."""
    aspects = {s.code: s.aspect for s in model.catalogue.signs}
    features, targets, frame_of = [], [], []
    for k, frame in enumerate(frames):
        xyxy = np.asarray(frame.truth.xyxy, dtype=np.float64).reshape(-1, 4)
        usable = (xyxy[:, 2:] - xyxy[:, :2]).max(axis=1) >= MIN_SIDE_PX
        xyxy = xyxy[usable]
        if len(xyxy) == 0:
            continue
        upright = upright_boxes(xyxy, np.asarray(frame.truth.labels)[usable], aspects)
        rgb = frame.rgb()
        windows = np.array([w for box in xyxy for w in jittered_windows(box, per_box, rng)])
        canvases = np.stack([crop_canvas(rgb, w, canvas_px) for w in windows])
        features.append(canvas_batch_features(model.net.features, canvases))
        targets.append(offsets_to(np.repeat(upright, per_box, axis=0), windows))
        frame_of.append(np.full(len(windows), k))
    if not features:
        raise DatasetError(f"none of the {len(frames)} frames has a true box of {MIN_SIDE_PX:g} px or more")
    return np.concatenate(features), np.concatenate(targets), np.concatenate(frame_of)


def fit_box_regressor(
    model: DetectorModel,
    frames: Sequence[LabelledImage],
    per_box: int = 6,
    seed: int = 0,
    held_out: float = 0.2,
) -> tuple[BoxRegressor, dict[str, Any]]:
    """The regression fitted on ``frames`` (penalty chosen on the last ``held_out`` of them, then refitted on
    all) and its record: examples, the penalty, and the held-out spread of each offset before and after."""
    x, y, frame_of = regression_examples(model, frames, per_box, np.random.default_rng(seed))
    first_held_out = round((1.0 - held_out) * len(frames))
    test = frame_of >= first_held_out
    if test.all() or not test.any():
        raise DatasetError(f"{len(frames)} frames are too few to hold some out for the box regression")
    results = {}
    for alpha in ALPHAS:
        fit = Ridge(alpha=alpha).fit(x[~test], y[~test])
        results[alpha] = np.std(y[test] - fit.predict(x[test]), axis=0)
    best = min(ALPHAS, key=lambda a: float(results[a][0]))  # the size: what a box distance reads
    fit = Ridge(alpha=best).fit(x, y)
    regressor = BoxRegressor(fit.coef_.astype(np.float32), fit.intercept_.astype(np.float32))
    record = {
        "frames": len(frames),
        "examples": len(y),
        "per_box": per_box,
        "seed": seed,
        "alpha": best,
        "held_out_frames": len(frames) - first_held_out,
        "held_out_sd_before": [round(float(v), 4) for v in np.std(y[test], axis=0)],
        "held_out_sd_after": [round(float(v), 4) for v in results[best]],
        "offsets": ["log size", "centre x / window", "centre y / window"],
    }
    log.info(
        "box regression: %d examples, alpha %g, held-out size sd %.3f -> %.3f",
        len(y),
        best,
        float(np.std(y[test, 0])),
        float(results[best][0]),
    )
    return regressor, record


def add_box_regression(
    model: DetectorModel,
    frames: Sequence[LabelledImage],
    per_box: int = 12,
    seed: int = 0,
    provenance: dict[str, Any] | None = None,
) -> DetectorModel:
    """``model`` with a box regression fitted on ``frames`` (its own replaced: it is refitted from the box
    rules' boxes); the record, with ``provenance``, lands in the model's ``box_regression`` provenance."""
    revision = git_revision()  # of the code that fits, which may change on disk while it runs
    plain = model.with_net(box_regressor=None)
    unknown = sorted({str(c) for f in frames for c in f.truth.labels} - set(model.catalogue.codes))
    if unknown:  # a misspelt non-square class would learn a square box
        log.warning(
            "box regression: classes not in the model's catalogue, their boxes taken as square: %s",
            ", ".join(unknown),
        )
    regressor, record = fit_box_regressor(plain, frames, per_box=per_box, seed=seed)
    record = {**record, "git_revision": revision, **(provenance or {})}
    history = {**model.provenance, "box_regression": record}
    return plain.with_net(box_regressor=regressor, provenance=history)


def retune_thresholds(
    model: DetectorModel,
    validation: Sequence[LabelledImage],
    source: str,
    false_box_budget: float | None,
    shrink_boxes: float,
    t_c_beta: float,
) -> DetectorModel:
    """t_c tuned again on the validation frames' final boxes, which the regression just moved: a box
    that now overlaps its sign by more than half counts as found, so the F-beta cut moves with it."""
    from geosigns.train.thresholds import tune_thresholds

    tuned, thresholds, rule = tune_thresholds(
        model, validation, false_box_budget=false_box_budget, shrink_boxes=shrink_boxes, beta=t_c_beta
    )
    thresholds.warn_fallbacks()
    record = {**rule, "validation": source, "images": len(validation), "thresholds": thresholds.record()}
    history = {
        **model.provenance,
        "box_regression": {**model.provenance["box_regression"], "retuned": record},
    }
    return tuned.with_net(provenance=history)
