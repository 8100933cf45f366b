"""Running a detector model over image files: the ``detect_images`` stage function."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from geosigns.config import DetectConfig
from geosigns.dataset import printable_name
from geosigns.detect.boxes import Boxes, candidates, select_boxes
from geosigns.detect.fcn import Floor, Timings, probability_maps, scale_factors
from geosigns.detect.model import DetectorModel
from geosigns.detect.refine import regress_boxes
from geosigns.errors import DatasetError
from geosigns.images import read_image
from geosigns.records import DETECTION_COLUMNS

log = logging.getLogger(__name__)


def model_scales(model: DetectorModel, cfg: DetectConfig, width_px: int | None = None) -> list[float]:
    """The image pyramid for an image ``width_px`` wide: the config's values where set, else the model's
    (whose first scale drops for images wider than its ``max_width_px``)."""
    first = model.scales.first_scale if cfg.first_scale is None else cfg.first_scale
    limit = model.scales.max_width_px
    if cfg.first_scale is None and limit is not None and width_px is not None and width_px > limit:
        first *= limit / width_px
    n = model.scales.n_scales if cfg.n_scales is None else cfg.n_scales
    factor = model.scales.factor if cfg.scale_factor is None else cfg.scale_factor
    return scale_factors(first, n, factor)


def select(model: DetectorModel, cfg: DetectConfig, candidate_boxes: Boxes, apply_thresholds: bool) -> Boxes:
    """The model's box rules (:func:`select_boxes`) with the config's NMS overlaps where set."""
    return select_boxes(
        candidate_boxes,
        {s.code: s.parts for s in model.catalogue.signs},
        class_nms_iou=model.class_nms_iou if cfg.class_nms_iou is None else cfg.class_nms_iou,
        nms_iou=model.nms_iou if cfg.nms_iou is None else cfg.nms_iou,
        thresholds=model.thresholds if apply_thresholds else None,
        part_suppression=model.part_suppression,
        part_bonus=model.part_bonus,
        box_voting=model.box_voting,
        box_aspects=model.box_aspects,
        box_scales=model.box_scales,
    )


def refine(model: DetectorModel, image_rgb: np.ndarray, boxes: Boxes) -> Boxes:
    """The final boxes moved onto their signs by the model's box regression, where it has one."""
    if model.box_regressor is None:
        return boxes
    return regress_boxes(boxes, image_rgb, model.net.features, model.box_regressor)


def candidate_boxes(
    model: DetectorModel, image_rgb: np.ndarray, cfg: DetectConfig, timings: Timings | None = None
) -> Boxes:
    """Every window of one uint8 RGB image scoring at least t_min for a sign class, before any NMS."""
    floor = Floor(cfg.t_min, tuple(model.sign_columns))
    scales = model_scales(model, cfg, image_rgb.shape[1])
    maps = probability_maps(model.net, image_rgb, scales, timings, floor, cfg.gate)
    return candidates(maps, model.sign_columns, cfg.t_min)


def detect_image(
    model: DetectorModel,
    image_rgb: np.ndarray,
    cfg: DetectConfig,
    apply_thresholds: bool = True,
    timings: Timings | None = None,
) -> Boxes:
    """Boxes of one uint8 RGB image; without thresholds every box above t_min survives (for PR curves).
    ``timings`` collects the seconds of each step (resize, gate, cnn, colour, forest, head, boxes)."""
    found = candidate_boxes(model, image_rgb, cfg, timings)
    started = time.perf_counter()
    boxes = refine(model, image_rgb, select(model, cfg, found, apply_thresholds))
    if timings is not None:
        timings["boxes"] = timings.get("boxes", 0.0) + time.perf_counter() - started
    return boxes


def detect_images(
    model: DetectorModel, paths: Iterable[Path], cfg: DetectConfig, apply_thresholds: bool = True
) -> pd.DataFrame:
    """One row per box (DETECTION_COLUMNS, original-image pixels). Unreadable images are skipped with a
    warning and listed in ``frame.attrs["skipped"]``. Without thresholds: every box down to t_min."""
    rows = []
    skipped = []
    for path in paths:
        try:
            image = read_image(Path(path))
        except DatasetError as exc:
            log.warning("skipping %s", exc)
            skipped.append(str(path))
            continue
        boxes = detect_image(model, image, cfg, apply_thresholds)
        name = printable_name(path)  # a CSV takes no bytes of another encoding
        for (x1, y1, x2, y2), score, code in zip(boxes.xyxy, boxes.scores, boxes.labels, strict=True):
            rows.append((name, code, float(score), float(x1), float(y1), float(x2), float(y2)))
    frame = pd.DataFrame(rows, columns=list(DETECTION_COLUMNS))
    frame.attrs["skipped"] = skipped
    return frame
