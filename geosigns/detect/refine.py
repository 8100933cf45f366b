"""Box regression: each final box moved and resized onto its sign, from CNN^F features of a canvas around it.

A box from window scores alone is only as fine as the pyramid: scales 1.3 apart, windows 4 px apart, and a
window's score flat across half a step either side of a sign (training teaches those windows as positives).
Box voting averages the candidates, but on tours the boxes kept a 5–6 % spread in size, and every percent of
box height is a percent of the sign's distance (:mod:`geosigns.localize.project`). R-CNN's fix (Girshick et
al. 2014, bounding-box regression): a linear map from the features of the detected window to the true box's
offset. Here the features are relu3 over a canvas 1.5× the window (a 5×5 grid of patch features, which sees
where the sign's rim falls, where one relu3 vector of the window alone is trained to be blind to it), and
the offset is the log ratio of the sign's longer side to the window's box and the centre shift in window
sides — the longer side as the sign's height implies it (its height × its aspect), which a sign turned
about its post keeps, where its width does not. Trained by
:func:`geosigns.train.box_regression.fit_box_regressor` on jittered windows of true boxes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geosigns.detect.boxes import Boxes
from geosigns.detect.crops import crop_canvas, sign_window
from geosigns.detect.fcn import FcnFeatures
from geosigns.detect.features import preprocess

CANVAS_PX = 48
"""Canvas side: the 32-px window in the middle of 8 px of context a side (relu3 on it: a 5×5 grid)."""
MAX_LOG_STEP = float(np.log(1.3))
"""A correction is clipped to one pyramid step in size (and to a quarter of the window in position): a
box the regression would move further is not one of the windows it learnt from."""
MAX_SHIFT = 0.25


@dataclass(frozen=True)
class BoxRegressor:
    """``offset = weight @ features + bias``: the sign's log size ratio and centre, in window units."""

    weight: np.ndarray  # (3, D·g²) float32, D the feature channels, g = features.output_size(canvas_px)
    bias: np.ndarray  # (3,) float32
    canvas_px: int = CANVAS_PX

    def __post_init__(self) -> None:
        if self.weight.ndim != 2 or self.weight.shape[0] != 3 or self.bias.shape != (3,):
            raise ValueError(
                f"box regression must be (3, D) + (3,), not {self.weight.shape} + {self.bias.shape}"
            )

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Offsets (N, 3) of canvas features (N, D·g²), clipped to the range the regression learnt."""
        out = features @ self.weight.T.astype(np.float64) + self.bias
        out[:, 0] = np.clip(out[:, 0], -MAX_LOG_STEP, MAX_LOG_STEP)
        out[:, 1:] = np.clip(out[:, 1:], -MAX_SHIFT, MAX_SHIFT)
        return out


def box_windows(xyxy: np.ndarray) -> np.ndarray:
    """The detection window (N, 4) of each box: a square about its centre, the box its central 75 %."""
    return np.array([sign_window(b) for b in np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)])


def canvas_features(
    features: FcnFeatures, image_rgb: np.ndarray, windows: np.ndarray, canvas_px: int
) -> np.ndarray:
    """Flattened relu3 grids (N, D·g²) of each window's canvas in one uint8 RGB image."""
    if len(windows) == 0:
        return np.zeros((0, 0))
    canvases = np.stack([crop_canvas(image_rgb, w, canvas_px) for w in windows])
    return canvas_batch_features(features, canvases)


def canvas_batch_features(features: FcnFeatures, canvases: np.ndarray) -> np.ndarray:
    """Flattened features (N, D·g²) of uint8 RGB canvases (N, c, c, 3)."""
    out = features(preprocess(canvases).to(next(features.parameters()).device))  # FcnFeatures: no_grad
    return out.reshape(len(canvases), -1).cpu().numpy().astype(np.float64)


def apply_offsets(xyxy: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Boxes (N, 4) scaled by exp(offset 0) about their window's centre moved by offsets 1–2 window sides;
    a box keeps its aspect (a plate stays a plate)."""
    xyxy = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    windows = box_windows(xyxy)
    side = windows[:, 2] - windows[:, 0]
    centre = (xyxy[:, :2] + xyxy[:, 2:]) / 2 + offsets[:, 1:] * side[:, None]
    half = (xyxy[:, 2:] - xyxy[:, :2]) / 2 * np.exp(offsets[:, :1])
    return np.concatenate([centre - half, centre + half], axis=1)


def regress_boxes(
    boxes: Boxes, image_rgb: np.ndarray, features: FcnFeatures, regressor: BoxRegressor
) -> Boxes:
    """The boxes moved onto their signs; scores and labels stay."""
    if len(boxes) == 0:
        return boxes
    found = canvas_features(features, image_rgb, box_windows(boxes.xyxy), regressor.canvas_px)
    return Boxes(apply_offsets(boxes.xyxy, regressor.predict(found)), boxes.scores, boxes.labels)
