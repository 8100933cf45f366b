"""GPS spikes: fixes that jump away from the track and straight back are dropped, turns are not."""

from __future__ import annotations

import numpy as np
import pandas as pd

from geosigns.ingest.track import clean_gps, gps_spikes

LAT0, LON0 = 52.5, 13.4
M_PER_DEG = 111_195.0


def _fixes(east_m: np.ndarray, north_m: np.ndarray, step_s: float = 1.0) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "time_s": 1.7e9 + step_s * np.arange(len(east_m)),
            "lat": LAT0 + north_m / M_PER_DEG,
            "lon": LON0 + east_m / (M_PER_DEG * np.cos(np.radians(LAT0))),
        }
    )


def test_a_fix_that_jumps_away_and_back_is_dropped_and_reported() -> None:
    rng = np.random.default_rng(0)
    east = 5.0 * np.arange(40.0) + rng.normal(0, 0.3, 40)
    north = rng.normal(0, 0.3, 40)
    north[12] += 12.0  # a multipath jump across the road
    east[30] += 15.0  # and one along it
    cleaned, problems = clean_gps(_fixes(east, north), "gps.csv")
    assert len(cleaned) == 38 and 1.7e9 + 12 not in set(cleaned["time_s"])
    assert problems == [
        "gps.csv: dropped 2 GPS fixes that jump away and straight back (more than 6 m off the line of "
        "their neighbours; multipath)"
    ]


def test_real_turns_and_smooth_errors_are_kept() -> None:
    # a 90° corner at SimRa's 3 s fixes (15 m apart: the corner fix is 7.5 m off its neighbours' line),
    # a U-turn at walking pace, and Gauss–Markov-like drift of a few metres
    east = np.r_[np.arange(0.0, 150.0, 15.0), np.full(10, 150.0)]
    north = np.r_[np.zeros(10), np.arange(0.0, 150.0, 15.0)]
    assert not gps_spikes(_fixes(east, north, step_s=3.0)).any()
    walk = np.r_[np.arange(0.0, 10.0), np.arange(10.0, 0.0, -1.0)]
    assert not gps_spikes(_fixes(walk, np.zeros(len(walk)))).any()
    drift = 3.0 * np.sin(np.arange(60.0) / 10.0)
    assert not gps_spikes(_fixes(5.0 * np.arange(60.0), drift)).any()
