"""Cutting windows out of images the way the detector sees them: one definition for training and run time."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from geosigns.detect.features import PATCH_PX, SIGN_FRACTION


def interpolation(image: np.ndarray) -> int:
    """Area averaging for a crop larger than a window (no aliasing, as the pyramid's resize), linear for
    one of a window or less; decided by the window, not the output size (a 33-47 px region drawn onto a
    48 px canvas is averaged too, in training and detection alike)."""
    return cv2.INTER_AREA if min(image.shape[:2]) > PATCH_PX else cv2.INTER_LINEAR


def crop_window(image_rgb: np.ndarray, window_xyxy: Sequence[float], out_px: int = PATCH_PX) -> np.ndarray:
    """Cut a (possibly partly outside) window, to the nearest pixel, and resize it to out_px²; pixels
    outside the image repeat its border."""
    height, width = image_rgb.shape[:2]
    x1, y1, x2, y2 = (round(v) for v in window_xyxy)
    x2, y2 = max(x2, x1 + 1), max(y2, y1 + 1)
    pad = max(0, -x1, -y1, x2 - width, y2 - height)
    if pad:
        image_rgb = cv2.copyMakeBorder(image_rgb, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
    region = image_rgb[y1 + pad : y2 + pad, x1 + pad : x2 + pad]
    return cv2.resize(region, (out_px, out_px), interpolation=interpolation(region))


def crop_canvas(image_rgb: np.ndarray, window_xyxy: Sequence[float], canvas_px: int = PATCH_PX) -> np.ndarray:
    """The window with some context, resized so that the window spans the central PATCH_PX of a
    ``canvas_px`` square (room for a trainer's shifts); ``canvas_px == PATCH_PX`` is :func:`crop_window`."""
    x1, y1, x2, y2 = (float(v) for v in window_xyxy)
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    half_w, half_h = (x2 - x1) * canvas_px / PATCH_PX / 2, (y2 - y1) * canvas_px / PATCH_PX / 2
    return crop_window(image_rgb, (cx - half_w, cy - half_h, cx + half_w, cy + half_h), canvas_px)


def sign_window(box_xyxy: Sequence[float] | np.ndarray) -> tuple[float, float, float, float]:
    """The detection window around a box: the box is its central SIGN_FRACTION (crop convention)."""
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    cx, cy, half = (x1 + x2) / 2, (y1 + y2) / 2, max(x2 - x1, y2 - y1) / SIGN_FRACTION / 2
    return cx - half, cy - half, cx + half, cy + half


def window_box(window_xyxy: Sequence[float]) -> np.ndarray:
    """The box a detection window reports: its central SIGN_FRACTION (the inverse of :func:`sign_window`)."""
    x1, y1, x2, y2 = (float(v) for v in window_xyxy)
    cx, cy, half = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) * SIGN_FRACTION / 2
    return np.array([cx - half, cy - half, cx + half, cy + half])
