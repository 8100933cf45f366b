"""A camera heading that follows the GPS course while riding and stays put when the course is noise.

Below HOLD_BELOW_SPEED_MPS the direction between successive fixes is dominated by GPS jitter (a rider
waiting at a light "turns" by tens of degrees between fixes), so the last heading seen while moving is
held; before the first moving fix the first moving heading is used.

With a gyroscope and an accelerometer the heading is **gyro-aided** (a complementary filter): the yaw
rate (the gyroscope projected on "up", the low-passed accelerometer, so any phone mount works) is
integrated, and the GPS course only corrects the integral's slow offset, averaged over GYRO_BLEND_S.
Each fix's course is a few degrees off (a phone's course noise, or the derivative of a drifting
position), and a degree is half a metre across at 30 m: the integrated gyroscope follows turns without
lag, and through stops. The gyroscope is used only where it earns it: the aided heading must follow the
moving fixes' course better (GYRO_MUST_EXPLAIN) than the course smoothed the same way without
it. On the simulator's handlebar phone it does, and frame heading errors fall from 2.8–3.2° to
0.8–1.4° RMS; on the two real SimRa rides in ../shared (phones in a pocket, yaw swamped by the rider's
body) it does not (13.5–14.2° against 10.0–12.8°; benchmarks/ingest/headings.md),
nor does a gyroscope that records zeros, other units or another axis; those tours keep the course, with
a note.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.integrate import cumulative_trapezoid
from scipy.ndimage import gaussian_filter1d

HOLD_BELOW_SPEED_MPS = 1.0
GYRO_BLEND_S = 10.0
"""Time scale (Gaussian σ) over which the GPS course corrects the integrated yaw: long enough to average
1 Hz course noise about 7-fold, short against a phone gyroscope's bias drift."""
UP_SMOOTH_S = 1.0
"""Low-pass (Gaussian σ) of the accelerometer for the up direction: bumps and pedalling average out."""
MAX_GYRO_GAP_S = 1.0
"""A gap in the gyroscope series longer than this breaks the integral; each piece is aided on its own."""
STEADY_COURSE_DEG = 1.0
"""A course within this (RMS) of its smoothed form has no noise for the gyroscope to take out."""
GYRO_MUST_EXPLAIN = 0.9
"""The aided heading's RMS difference from the course must be below this share of the smoothed course's
(both hold the course's own noise, so on a gentle route with a good gyroscope the share is near 0.8)."""


def _moving(course_deg: np.ndarray, speed_mps: np.ndarray) -> np.ndarray:
    """Fixes whose course means something: a known course at HOLD_BELOW_SPEED_MPS or faster."""
    return (speed_mps >= HOLD_BELOW_SPEED_MPS) & np.isfinite(course_deg)


def heading_series(course_deg: np.ndarray, speed_mps: np.ndarray) -> np.ndarray:
    """Course where the rider moves, held across slow and stopped stretches; NaN if never moving."""
    moving = _moving(course_deg, speed_mps)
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


def yaw_rate(gyroscope: pd.DataFrame, accelerometer: pd.DataFrame) -> np.ndarray:
    """Compass-heading rate (rad/s, clockwise positive) at the gyroscope's times: minus the angular
    velocity about "up" (the right-handed rotation about up turns the rider anticlockwise)."""
    t = gyroscope["time_s"].to_numpy(dtype=float)
    ta = accelerometer["time_s"].to_numpy(dtype=float)
    acc = accelerometer[["x", "y", "z"]].to_numpy(dtype=float)
    if len(ta) > 1:
        acc = gaussian_filter1d(acc, UP_SMOOTH_S / max(float(np.median(np.diff(ta))), 1e-3), axis=0)
    up = np.column_stack([np.interp(t, ta, acc[:, k]) for k in range(3)])
    up /= np.maximum(np.linalg.norm(up, axis=1), 1e-9)[:, None]
    omega = gyroscope[["x", "y", "z"]].to_numpy(dtype=float)
    return -np.einsum("ij,ij->i", omega, up)


def gyro_aided_heading(
    times_s: np.ndarray,
    fix_time_s: np.ndarray,
    course_deg: np.ndarray,
    speed_mps: np.ndarray,
    gyro_time_s: np.ndarray,
    rate_rad_s: np.ndarray,
) -> tuple[np.ndarray, float]:
    """Heading (degrees) at ``times_s``: the integrated yaw rate plus the GPS course's smoothed offset,
    per unbroken piece of the gyroscope series; NaN outside the pieces and in pieces without a moving
    fix. Also the RMS difference (degrees) between the aided heading and the moving fixes' course."""
    out = np.full(len(times_s), np.nan)
    moving = _moving(course_deg, speed_mps)
    misfit: list[np.ndarray] = []
    breaks = np.flatnonzero(np.diff(gyro_time_s) > MAX_GYRO_GAP_S) + 1
    for piece in np.split(np.arange(len(gyro_time_s)), breaks):
        if len(piece) < 2:
            continue
        tg = gyro_time_s[piece]
        yaw_deg = np.degrees(cumulative_trapezoid(rate_rad_s[piece], tg, initial=0.0))
        fixes = np.flatnonzero(moving & (fix_time_s >= tg[0]) & (fix_time_s <= tg[-1]))
        inside = (times_s >= tg[0]) & (times_s <= tg[-1])
        if len(fixes) == 0 or not inside.any():
            continue
        offset = np.radians(course_deg[fixes] - np.interp(fix_time_s[fixes], tg, yaw_deg))
        step_s = float(np.median(np.diff(fix_time_s[fixes]))) if len(fixes) > 1 else 1.0
        sigma = GYRO_BLEND_S / max(step_s, 1e-3)
        smooth = np.degrees(
            np.arctan2(
                gaussian_filter1d(np.sin(offset), sigma, mode="nearest"),
                gaussian_filter1d(np.cos(offset), sigma, mode="nearest"),
            )
        )
        at_fixes = (np.interp(fix_time_s[fixes], tg, yaw_deg) + smooth) % 360.0
        misfit.append(((at_fixes - course_deg[fixes] + 180.0) % 360.0) - 180.0)
        offset_at = interp_circular_deg(times_s[inside], fix_time_s[fixes], smooth)
        out[inside] = (np.interp(times_s[inside], tg, yaw_deg) + offset_at) % 360.0
    rms = float(np.sqrt(np.mean(np.concatenate(misfit) ** 2))) if misfit else float("nan")
    return out, rms


def aid_frame_headings(
    frames: pd.DataFrame,
    gps: pd.DataFrame,
    gyroscope: pd.DataFrame | None,
    accelerometer: pd.DataFrame | None,
    heading_offset_deg: float,
) -> tuple[pd.DataFrame, list[str]]:
    """The frames with gyro-aided headings where the tour has both sensors (others keep the course's)."""
    if gyroscope is None or accelerometer is None or len(gyroscope) < 2 or len(accelerometer) < 2:
        return frames, []
    gyro_t = gyroscope["time_s"].to_numpy(dtype=float)
    t_fix, course, speed = (gps[c].to_numpy(dtype=float) for c in ("time_s", "course_deg", "speed_mps"))

    def aided_by(rate_rad_s: np.ndarray) -> tuple[np.ndarray, float]:
        times = frames["time_s"].to_numpy(dtype=float)
        return gyro_aided_heading(times, t_fix, course, speed, gyro_t, rate_rad_s)

    aided, misfit_deg = aided_by(yaw_rate(gyroscope, accelerometer))
    _, smoothing_deg = aided_by(np.zeros(len(gyro_t)))  # the course smoothed the same way, alone
    if not np.isfinite(misfit_deg) or smoothing_deg < STEADY_COURSE_DEG:
        return frames, []  # no moving fix the gyroscope overlaps, or a course with nothing to take out
    if not misfit_deg < GYRO_MUST_EXPLAIN * smoothing_deg:
        return frames, [
            f"the gyroscope does not follow the GPS course (RMS {misfit_deg:.0f}° apart, the course "
            f"smoothed alone {smoothing_deg:.0f}°; a phone in a pocket?): frame headings come from the "
            "GPS course alone"
        ]
    frames = frames.copy()
    known = np.isfinite(aided)
    frames.loc[known, "heading_deg"] = (aided[known] + heading_offset_deg) % 360.0
    return frames, []
