"""The two motion cues of paper V-B, as per-time signals on a uniform grid.

Both series are resampled to RESAMPLE_HZ first, because GPS (~1/3 Hz in SimRa) and phone sensors
(4–8 Hz, jittery) are irregular and a Gaussian's σ must be a time span, not a sample count.

Interpretation of the paper's constants (written in garbled units: "2 km/h²", "1.5 g", "10 g"): each is
the σ of a Gaussian in **seconds**. The bump cue compares the short-span and long-span average of the
*power of the dynamic part* of the acceleration norm, d(t)² with d = ‖a‖ − G_long(‖a‖): the raw norm is
dominated by gravity (≈9.81 m/s² plus a sensor bias), so a ratio of smoothed raw norms stays within a few
percent of 1 and no k > 1 could ever fire; subtracting the long-term mean (gravity + bias, whatever the
phone's orientation) leaves the shaking. Its power (not amplitude) is averaged because on the real SimRa
rides the amplitude ratio hardly ever reaches 2.8 (it is ≈ 1.3 at the 90th percentile), while the power
ratio exceeds k = 2.8 at ~1 % of the frames: distinct jolts, as the paper intends.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d

RESAMPLE_HZ = 10.0


def _grid(times_s: np.ndarray) -> np.ndarray:
    n = int(np.floor((times_s[-1] - times_s[0]) * RESAMPLE_HZ)) + 1
    return times_s[0] + np.arange(n) / RESAMPLE_HZ


def speed_change_mps2(gps: pd.DataFrame, at_s: np.ndarray, sigma_s: float) -> np.ndarray:
    """dv/dt (m/s², negative = slowing down) from a derivative-of-Gaussian over GPS speed, at ``at_s``."""
    t = gps["time_s"].to_numpy(dtype=float)
    speed = gps["speed_mps"].to_numpy(dtype=float)
    known = np.isfinite(speed)
    if known.sum() < 2:
        return np.full(len(at_s), np.nan)
    t, speed = t[known], speed[known]
    grid = _grid(t)
    derivative = (
        gaussian_filter1d(np.interp(grid, t, speed), sigma_s * RESAMPLE_HZ, order=1, mode="nearest")
        * RESAMPLE_HZ
    )
    return _at(at_s, grid, derivative)


def bump_ratio(
    accelerometer: pd.DataFrame | None, at_s: np.ndarray, short_sigma_s: float, long_sigma_s: float
) -> np.ndarray:
    """Short-span over long-span mean power of the dynamic acceleration norm at ``at_s`` (NaN: no data)."""
    if accelerometer is None or len(accelerometer) < 2:
        return np.full(len(at_s), np.nan)
    t = accelerometer["time_s"].to_numpy(dtype=float)
    norm = np.linalg.norm(accelerometer[["x", "y", "z"]].to_numpy(dtype=float), axis=1)
    grid = _grid(t)
    norm = np.interp(grid, t, norm)
    power = (norm - gaussian_filter1d(norm, long_sigma_s * RESAMPLE_HZ, mode="nearest")) ** 2
    short = gaussian_filter1d(power, short_sigma_s * RESAMPLE_HZ, mode="nearest")
    long = gaussian_filter1d(power, long_sigma_s * RESAMPLE_HZ, mode="nearest")
    ratio = np.divide(short, long, out=np.zeros_like(short), where=long > 1e-9)
    return _at(at_s, grid, ratio)


def _at(at_s: np.ndarray, grid: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Values at ``at_s``; NaN outside the series (no extrapolation of a cue)."""
    out = np.interp(at_s, grid, values)
    out[(at_s < grid[0]) | (at_s > grid[-1])] = np.nan
    return out
