"""Hard negatives: the current detector's false boxes on frames whose signs are known, as background.

Each mining frame is a :class:`~geosigns.evaluate.labelled.LabelledImage` whose ``truth`` lists *every*
sign in it (of any class, or labelled anything), or none for a sign-free frame. The detector runs over
every window (all candidates down to t_min, no t_c); a box whose detection window (the box is its central
``SIGN_FRACTION``, the crop convention) touches no true box is a false positive, and its window becomes a
``background`` example. Windows touching a sign are left alone: a confusion between two sign classes is
not background. The highest-scoring ``limit`` windows over all frames are kept (the detector's worst
mistakes first).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from geosigns.config import DetectConfig
from geosigns.detect.boxes import iou_matrix
from geosigns.detect.crops import crop_canvas, sign_window
from geosigns.detect.features import PATCH_PX
from geosigns.detect.model import BACKGROUND, DetectorModel
from geosigns.evaluate.labelled import LabelledImage, detect_variants
from geosigns.train.examples import ExampleSet

log = logging.getLogger(__name__)


def mine_hard_negatives(
    model: DetectorModel,
    frames: Sequence[LabelledImage],
    limit: int,
    cfg: DetectConfig | None = None,
    canvas_px: int = PATCH_PX,
) -> tuple[ExampleSet, int]:
    """Up to ``limit`` false-positive windows of ``model`` on ``frames`` as background examples (cut as
    ``canvas_px`` canvases, :func:`~geosigns.detect.crops.crop_canvas`), and how many false boxes
    there were to choose from (what a model record keeps of the mining)."""
    cfg = DetectConfig() if cfg is None else cfg
    # by the frame's index, not its name: two tours' frames may share one (frame_00001.jpg)
    candidates: list[tuple[float, int, tuple[float, float, float, float]]] = []
    found = detect_variants(model, frames, cfg, [model.combine])[model.combine]
    for i, (frame, boxes) in enumerate(zip(frames, found, strict=True)):
        clear = np.asarray(frame.truth.xyxy, dtype=np.float64).reshape(-1, 4)
        for xyxy, score in zip(boxes.xyxy, boxes.scores, strict=True):
            window = sign_window(xyxy)
            if len(clear) and (iou_matrix(np.array([window]), clear) > 0).any():
                continue
            candidates.append((float(score), i, window))
    candidates.sort(key=lambda item: -item[0])
    chosen = candidates[: max(limit, 0)]
    if not chosen:
        log.info("mining: %d false boxes on %d frames, none kept", len(candidates), len(frames))
        return ExampleSet.empty(), len(candidates)
    patches: list[np.ndarray] = [np.zeros(0)] * len(chosen)
    for i in dict.fromkeys(f for _, f, _ in chosen):  # each frame read once; patches in score order
        rgb = frames[i].rgb()
        for k, (_, f, window) in enumerate(chosen):
            if f == i:
                patches[k] = crop_canvas(rgb, window, canvas_px)
    sources = [f"mined:{frames[f].name}:{w[0]:.0f},{w[1]:.0f},{w[2] - w[0]:.0f}" for _, f, w in chosen]
    log.info(
        "mining: %d hard negatives of %d false boxes on %d frames", len(chosen), len(candidates), len(frames)
    )
    mined = ExampleSet(
        np.stack(patches), np.array([BACKGROUND] * len(patches), object), np.array(sources, object)
    )
    return mined, len(candidates)
