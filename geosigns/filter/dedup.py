"""De-duplication: of frames the motion filter keeps, drop those that show what the last kept frame showed.

A candidate is kept when the rider moved at least ``min_distance_m`` or turned at least ``min_turn_deg``
since the last kept frame (a threshold left as None is not used; with both None nothing is dropped). This
thins the runs of near-identical frames taken while slowing to a stop.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from geosigns.geometry import angle_diff_deg, local_xy_m


def turn_deg(a_deg: float, b_deg: float) -> float:
    """Absolute smallest angle between two headings (NaN when either is unknown)."""
    return float(angle_diff_deg(b_deg, a_deg))


def dedup_mask(
    frames: pd.DataFrame, candidates: np.ndarray, min_distance_m: float | None, min_turn_deg: float | None
) -> np.ndarray:
    """Which of the ``candidates`` (bool per frame, frames sorted by time) survive de-duplication."""
    if min_distance_m is None and min_turn_deg is None:
        return candidates.copy()
    lat, lon = frames["lat"].to_numpy(), frames["lon"].to_numpy()
    x, y = local_xy_m(lat, lon, float(lat[0]), float(lon[0]))
    heading = frames["heading_deg"].to_numpy()
    keep = np.zeros(len(frames), dtype=bool)
    last: int | None = None
    for i in map(int, np.flatnonzero(candidates)):
        if last is not None:
            moved = min_distance_m is not None and np.hypot(x[i] - x[last], y[i] - y[last]) >= min_distance_m
            turned = min_turn_deg is not None and turn_deg(heading[last], heading[i]) >= min_turn_deg
            if not (moved or turned):
                continue
        keep[i], last = True, i
    return keep
