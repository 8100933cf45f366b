"""Images with known sign boxes, and a detector's boxes on them for every way of combining forest and head.

Validation (t_c, the choice of head), hard-negative mining and the window gate's training read the same
records: :class:`LabelledImage` holds its pixels or reads them from a file when asked, so that a long list
of user frames is never all in memory.
"""

from __future__ import annotations

import csv
import logging
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geosigns.catalogue import spelled_code
from geosigns.config import DetectConfig
from geosigns.detect import boxes as bx
from geosigns.detect.detector import candidate_boxes, model_scales, refine, select
from geosigns.detect.fcn import COMBINE_MODES, ScaleMap, combine_probabilities, resize_image
from geosigns.detect.features import PATCH_PX, preprocess
from geosigns.detect.gate import pass_mask
from geosigns.detect.model import BACKGROUND, OTHER, DetectorModel
from geosigns.errors import DatasetError
from geosigns.evaluate.detection import (
    all_false_positives,
    fmt,
    height_error,
    score_detections,
    truth_boxes,
)
from geosigns.images import read_image

log = logging.getLogger(__name__)

BOX_COLUMNS = ("image", "x1", "y1", "x2", "y2", "class")
"""The box CSV that training, validation and the rendered scenes share (pixels, paths relative to a root)."""


def read_box_rows(csv_path: Path) -> list[dict[str, str]]:
    """The rows of a box CSV; DatasetError when it is unreadable or lacks a column."""
    try:
        with csv_path.open(newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            missing = [c for c in BOX_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise DatasetError(
                    f"{csv_path} lacks column(s) {', '.join(missing)}; the header must be "
                    f"{','.join(BOX_COLUMNS)}"
                )
            return list(reader)
    except OSError as exc:
        raise DatasetError(f"cannot read box file {csv_path}: {exc.strerror}") from exc
    except (UnicodeDecodeError, csv.Error) as exc:
        raise DatasetError(f"{csv_path} is not a UTF-8 CSV file ({exc})") from exc


@dataclass(frozen=True)
class LabelledImage:
    """One image and its true boxes (every sign in it, for mining and the gate; the scored classes for
    validation). Either ``pixels`` (H, W, 3) uint8 RGB or ``path`` is given."""

    name: str
    truth: bx.Boxes
    pixels: np.ndarray | None = field(default=None, repr=False)
    path: Path | None = None

    def rgb(self) -> np.ndarray:
        if self.pixels is not None:
            return self.pixels
        if self.path is None:
            raise ValueError(f"labelled image {self.name} has neither pixels nor a path")
        image = read_image(self.path)
        height, width = image.shape[:2]
        xyxy = self.truth.xyxy
        outside = (xyxy[:, 0] < 0) | (xyxy[:, 1] < 0) | (xyxy[:, 2] > width) | (xyxy[:, 3] > height)
        if outside.any():  # a CSV of other images, or of another size: it would train on no sign
            box = [round(float(v), 1) for v in xyxy[np.flatnonzero(outside)[0]]]
            raise DatasetError(f"box {box} of image {self.name} lies outside it ({width}×{height} px)")
        return image


def read_labelled_csv(
    csv_path: Path,
    codes: Sequence[str] | None = None,
    image_root: Path | None = None,
    check_boxes: bool = False,
) -> list[LabelledImage]:
    """Images of a box CSV ``image,x1,y1,x2,y2,class`` (the training format; paths relative to
    ``image_root``, default the CSV's folder), one record per image in first-seen order. A row with only
    ``image`` filled in lists an image without signs. With ``codes``, boxes of other classes are
    dropped (a validation split scores the catalogue's classes; each is named in one warning, as a
    misspelt class would score its signs as false boxes), and ``DE_240`` reads as ``DE:240`` as in
    training. Images are read when used; with ``check_boxes`` once now, so that a box outside its image
    (a CSV of other images) fails before hours of training, not after."""
    root = csv_path.parent if image_root is None else image_root
    rows = read_box_rows(csv_path)
    if not rows:
        raise DatasetError(f"{csv_path} lists no images")
    known = None if codes is None else set(codes)
    dropped: Counter[str] = Counter()
    per_image: dict[str, list[tuple[list[float], str]]] = {}
    lines: dict[str, list[int]] = {}
    for line, row in enumerate(rows, start=2):
        name = str(row["image"] or "").strip()
        if not name:
            raise DatasetError(f"{csv_path} line {line}: the image column is empty")
        items = per_image.setdefault(name, [])
        fields = [str(row[c] or "").strip() for c in ("x1", "y1", "x2", "y2", "class")]
        if not any(fields):
            continue  # an image without signs
        try:
            box = [float(v) for v in fields[:4]]
        except ValueError:
            raise DatasetError(f"{csv_path} line {line}: box coordinates must be numbers") from None
        if not (box[2] > box[0] and box[3] > box[1]):
            raise DatasetError(f"{csv_path} line {line}: need x2 > x1 and y2 > y1, got {box}")
        code = fields[4] if known is None else spelled_code(fields[4], known)
        if code is not None:
            items.append((box, code))
            lines.setdefault(name, []).append(line)
        elif fields[4] != OTHER:
            dropped[fields[4]] += 1
    if dropped:
        log.warning(
            "%s: boxes of classes not in the catalogue are not scored: %s (a misspelt class's signs would "
            "count as false boxes)",
            csv_path,
            ", ".join(f"{code!r} ({n})" for code, n in sorted(dropped.items())),
        )
    out = []
    for name, items in per_image.items():
        path = root / name
        if not path.is_file():
            raise DatasetError(f"{csv_path}: image {path} does not exist")
        if check_boxes and items:
            height, width = read_image(path).shape[:2]
            for line, (box, _) in zip(lines[name], items, strict=True):
                if box[0] < 0 or box[1] < 0 or box[2] > width or box[3] > height:
                    raise DatasetError(
                        f"{csv_path} line {line}: box {box} lies outside {name} ({width}×{height} px)"
                    )
        out.append(LabelledImage(name, truth_boxes(items), path=path))
    return out


@torch.no_grad()
def detect_variants(
    model: DetectorModel,
    images: Sequence[LabelledImage],
    cfg: DetectConfig | None = None,
    variants: Sequence[str] | None = None,
) -> dict[str, list[bx.Boxes]]:
    """Every box down to t_min (no t_c) of each combine variant on each image, the CNN run once per image
    and scale. A model with both a forest and a head gives all four variants; otherwise its own. With the
    model's gate (and ``cfg.gate``), windows the gate rejects are background, as in the tiled path."""
    cfg = DetectConfig() if cfg is None else cfg
    net = model.net
    available = [
        v
        for v in COMBINE_MODES
        if (v == "head" or net.forest is not None) and (v == "forest" or net.head is not None)
    ]
    wanted = list(available if variants is None else variants)
    unknown = [v for v in wanted if v not in available]
    if unknown:
        raise ValueError(f"the model cannot combine as {unknown}; it offers {available}")
    background = model.classes.index(BACKGROUND) if BACKGROUND in model.classes else 0
    out: dict[str, list[bx.Boxes]] = {v: [] for v in wanted}
    for image in images:
        rgb = image.rgb()
        maps: dict[str, list[ScaleMap]] = {v: [] for v in wanted}
        for scale in model_scales(model, cfg, rgb.shape[1]):
            scaled = resize_image(rgb, scale)
            if min(scaled.shape[:2]) < PATCH_PX:
                continue
            tensor = preprocess(scaled[None])
            sx, sy = scaled.shape[1] / rgb.shape[1], scaled.shape[0] / rgb.shape[0]
            features = net.features(tensor)[0]
            dim, height, width = features.shape
            forest = head = None
            if net.forest is not None:
                rows = features.reshape(dim, -1).T.numpy()
                forest = torch.from_numpy(net.forest.predict_rows(rows)).T.reshape(-1, height, width)
            if net.head is not None:
                head = torch.softmax(net.head(features[None])[0], dim=0)
            keep = None
            if net.gate is not None and cfg.gate:
                keep = pass_mask(net.gate(tensor)[0, 0], net.gate_threshold)
            for v in wanted:
                if v == "forest":
                    assert forest is not None
                    probs = forest
                elif v == "head":
                    assert head is not None
                    probs = head
                else:
                    assert forest is not None and head is not None
                    probs = combine_probabilities(forest, head, v)
                values = probs.numpy().astype(np.float32, copy=True)
                if keep is not None:
                    values[:, ~keep] = 0.0
                    values[background, ~keep] = 1.0
                maps[v].append(ScaleMap(values, sx, sy))
        for v in wanted:
            found = select(model, cfg, bx.candidates(maps[v], model.sign_columns, cfg.t_min), False)
            out[v].append(refine(model, rgb, found))
    return out


def detect_candidates(
    model: DetectorModel, images: Sequence[LabelledImage], cfg: DetectConfig | None = None
) -> list[bx.Boxes]:
    """Every window down to t_min on each image, before any NMS, by the detector's own path: what box
    rules (NMS overlaps, t_c) are tuned on without running the network again."""
    cfg = DetectConfig() if cfg is None else cfg
    return [candidate_boxes(model, image.rgb(), cfg) for image in images]


def detect_labelled(
    model: DetectorModel, images: Sequence[LabelledImage], cfg: DetectConfig | None = None
) -> list[bx.Boxes]:
    """Every box down to t_min (no t_c) on each image, by the detector's own path (gated when the model
    has a gate and ``cfg.gate``): what ``geosigns detect --all-candidates`` prints."""
    from geosigns.detect.detector import detect_image

    cfg = DetectConfig() if cfg is None else cfg
    return [detect_image(model, image.rgb(), cfg, apply_thresholds=False) for image in images]


Sets = dict[str, tuple[list[LabelledImage], DetectConfig]]
"""Named evaluation sets: images and the detection settings to run them with."""


def score_sets(model: DetectorModel, sets: Sets) -> dict[str, Any]:
    """Scores of one model on every evaluation set at its own t_c: mAP over all candidates, precision /
    recall of its classes, false boxes of any class (also of classes without truth there), seconds, the
    height error of the boxes at t_c (:func:`~geosigns.evaluate.detection.height_error`). An empty set is
    left out."""
    codes = list(model.sign_columns.values())
    out: dict[str, Any] = {}
    for name, (images, cfg) in sets.items():
        if not images:
            log.info("%s: no images, not scored", name)
            continue
        started = time.perf_counter()
        found = detect_labelled(model, images, cfg)
        seconds = time.perf_counter() - started
        truths = [im.truth for im in images]
        present = [c for c in codes if c in _classes(truths)]
        scored = score_detections(found, truths, present, model.thresholds)
        false_boxes = all_false_positives(found, truths, model.thresholds)
        hits = sum(round(v["recall"] * v["n_truth"]) for v in scored["per_class"].values())
        scored["false_boxes_all_classes"] = false_boxes
        scored["false_boxes_per_image"] = round(false_boxes / len(images), 3)
        kept = hits + false_boxes
        scored["precision_all_classes"] = round(hits / kept, 4) if kept else None
        scored["seconds_per_image"] = round(seconds / len(images), 2)
        scored["box_height"] = height_error(found, truths, model.thresholds)
        out[name] = scored
        log.info("%s: mAP %s, false boxes %d", name, scored["map"], false_boxes)
    return out


def _classes(truths: Sequence[Any]) -> set[str]:
    return {str(c) for t in truths for c in t.labels}


SCORE_TABLE_HEADER = (
    "| set | images | boxes | model | mAP | P | R | false boxes | false/img | s/img |",
    "|---|---|---|---|---|---|---|---|---|---|",
)


def score_table(
    sizes: dict[str, dict[str, int]], results: dict[str, dict[str, Any]], models: Sequence[str]
) -> list[str]:
    """Markdown rows of :func:`score_sets` results per set and model (``results[model][set]``), the models
    in the given order; a model without results, or a set it has none for (an empty set), is left out."""
    lines = list(SCORE_TABLE_HEADER)
    for name, size in sizes.items():
        for who in models:
            if name not in results.get(who, {}):
                continue
            r = results[who][name]
            lines.append(
                f"| {name} | {size['images']} | {size['boxes']} | {who} | {fmt(r['map'])} | "
                f"{fmt(r['precision_all_classes'])} | {fmt(r['recall'])} | {r['false_boxes_all_classes']} | "
                f"{fmt(r['false_boxes_per_image'], 2)} | {r['seconds_per_image']} |"
            )
    return lines
