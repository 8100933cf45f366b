"""A camera heading that follows the GPS course while riding and stays put when the course is noise.

Below HOLD_BELOW_SPEED_MPS the direction between successive fixes is dominated by GPS jitter (a rider
waiting at a light "turns" by tens of degrees between fixes), so the last heading seen while moving is
held; before the first moving fix the first moving heading is used.
"""

from __future__ import annotations

import numpy as np

HOLD_BELOW_SPEED_MPS = 1.0


def heading_series(course_deg: np.ndarray, speed_mps: np.ndarray) -> np.ndarray:
    """Course where the rider moves, held across slow and stopped stretches; NaN if never moving."""
    moving = (speed_mps >= HOLD_BELOW_SPEED_MPS) & np.isfinite(course_deg)
    if not moving.any():
        return np.full(len(course_deg), np.nan)
    index = np.where(moving, np.arange(len(course_deg)), -1)
    last_moving = np.maximum.accumulate(index)
    last_moving[last_moving < 0] = int(np.argmax(moving))
    return np.asarray(course_deg, dtype=float)[last_moving] % 360.0


def interp_circular_deg(x: np.ndarray, xp: np.ndarray, deg: np.ndarray) -> np.ndarray:
    """Linear interpolation of angles along the shorter arc (359° → 1° passes through 0°, not 180°)."""
    rad = np.radians(deg)
    s = np.interp(x, xp, np.sin(rad))
    c = np.interp(x, xp, np.cos(rad))
    return np.degrees(np.arctan2(s, c)) % 360.0
