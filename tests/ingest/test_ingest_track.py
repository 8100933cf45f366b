"""GPS spikes and bursts: fixes that jump off the track and back are dropped (one fix) or shifted back
(a burst of several); turns, drift and a receiver's lasting reset are left alone."""

from __future__ import annotations

import numpy as np
import pandas as pd

from geosigns.ingest.track import clean_gps, gps_bursts, gps_spikes

LAT0, LON0 = 52.5, 13.4
M_PER_DEG = 111_195.0


def _fixes(
    east_m: np.ndarray, north_m: np.ndarray, step_s: float = 1.0, velocity_mps: np.ndarray | None = None
) -> pd.DataFrame:
    """Fixes 1 s apart (``step_s``); with ``velocity_mps`` (N, 2) the phone's Doppler speed and bearing."""
    fixes = pd.DataFrame(
        {
            "time_s": 1.7e9 + step_s * np.arange(len(east_m)),
            "lat": LAT0 + north_m / M_PER_DEG,
            "lon": LON0 + east_m / (M_PER_DEG * np.cos(np.radians(LAT0))),
        }
    )
    if velocity_mps is not None:
        fixes["speed_mps"] = np.hypot(velocity_mps[:, 0], velocity_mps[:, 1])
        fixes["bearing_deg"] = np.degrees(np.arctan2(velocity_mps[:, 0], velocity_mps[:, 1])) % 360.0
    return fixes


def _east_north_m(fixes: pd.DataFrame) -> np.ndarray:
    return np.column_stack(
        [
            (fixes["lon"] - LON0) * M_PER_DEG * np.cos(np.radians(LAT0)),
            (fixes["lat"] - LAT0) * M_PER_DEG,
        ]
    )


def _ride(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A 5 m/s ride east, then north after a right-angle corner at 60 s, with smooth GPS error: (N, 2)
    fixes and the phone's Doppler velocity."""
    rng = np.random.default_rng(seed)
    t = np.arange(float(n))[:, None]
    before = t < 60
    true = np.where(before, np.hstack([5 * t, 0 * t]), np.hstack([300 + 0 * t, 5 * (t - 60)]))
    velocity = np.where(before, [5.0, 0.0], [0.0, 5.0]) + rng.normal(0, 0.2, (n, 2))
    error = 2.0 * np.sin(t / np.array([15.0, 23.0])) + rng.normal(0, 0.2, (n, 2))
    return true + error, velocity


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


def test_a_burst_of_fixes_that_jump_off_and_back_is_shifted_back_onto_the_track() -> None:
    # multipath for 8 s, a 15 m step out and back; and two bursts that overlap (a step north, one east
    # 4 s later, back in the same order): 12 and 8 m where the phone reports its Doppler velocity, 16 and
    # 14 m where it does not (the median step of the neighbours predicts the step, with slack for turns)
    clean, velocity = _ride(120, seed=1)
    for given, north_m, east_m in ((velocity, 12.0, 8.0), (None, 16.0, 14.0)):
        noisy = clean.copy()
        noisy[20:28] += [10.6, 10.6]
        noisy[80:90] += [0.0, north_m]
        noisy[84:94] += [east_m, 0.0]
        cleaned, problems = clean_gps(_fixes(noisy[:, 0], noisy[:, 1], velocity_mps=given), "gps.csv")
        kept = np.flatnonzero(np.isin(1.7e9 + np.arange(120.0), cleaned["time_s"]))
        assert np.hypot(*(_east_north_m(cleaned) - clean[kept]).T).max() < 1.0
        shifted = (
            " GPS fixes of 2 bursts back onto the track (they jumped more than 6 m off the reported motion "
            "and back within 30 s, or off the track's first or last 10 s; multipath)"
        )
        assert len(kept) == 120 and problems == [f"gps.csv: shifted 22{shifted}"]  # no edge taken as a spike


def test_a_burst_the_ride_cuts_short_is_shifted_and_a_lasting_reset_is_not() -> None:
    clean, velocity = _ride(200, seed=2)
    cut = clean.copy()
    cut[192:] += [0.0, -14.0]  # the ride ends inside a burst
    cut[:3] += [12.0, 0.0]  # the first fixes, before the receiver settled
    offsets, n = gps_bursts(_fixes(cut[:, 0], cut[:, 1], velocity_mps=velocity))
    assert n == 2
    assert np.abs(offsets[192:] - [0.0, -14.0]).max() < 1.0
    assert np.abs(offsets[:3] - [12.0, 0.0]).max() < 1.0
    assert not offsets[3:192].any()
    for off in ([0], [199]):  # one fix off, the track's very first or last (had been left in place)
        edge = clean.copy()
        edge[off] += [20.0, 0.0]
        offsets, n = gps_bursts(_fixes(edge[:, 0], edge[:, 1], velocity_mps=velocity))
        assert n == 1 and np.abs(offsets[off] - [20.0, 0.0]).max() < 1.0
        assert not np.delete(offsets, off, axis=0).any()
    reset = clean.copy()
    reset[100:] += [9.0, 0.0]  # a receiver's reset mid-ride: which side is right is unknown
    assert gps_bursts(_fixes(reset[:, 0], reset[:, 1], velocity_mps=velocity))[1] == 0


def test_turns_drift_and_positions_that_lag_the_doppler_are_no_burst() -> None:
    # the ride's corner with and without Doppler; a chicane at 1 Hz without it (right, then left 5 s
    # later); positions that catch up with the reported speed over the first 5 s (no step, a drift)
    clean, velocity = _ride(150, seed=3)
    for given in (velocity, None):
        assert gps_bursts(_fixes(clean[:, 0], clean[:, 1], velocity_mps=given))[1] == 0
    t = np.arange(40.0)
    north = np.clip(t - 20, 0, 5) * 5.0
    east = 5.0 * t - north
    assert gps_bursts(_fixes(east, north))[1] == 0
    lag = clean.copy()
    lag[:6] += np.linspace(-35.0, 0.0, 6)[:, None] * [1.0, 0.0]
    assert gps_bursts(_fixes(lag[:, 0], lag[:, 1], velocity_mps=velocity))[1] == 0
    # single fixes that jump away and back (spikes, for gps_spikes), 13 and 17 s apart: no burst between
    spiky = clean.copy()
    spiky[[30, 43, 60]] += [[-1.6, 11.8], [10.7, -7.4], [22.5, -6.9]]
    assert gps_bursts(_fixes(spiky[:, 0], spiky[:, 1], velocity_mps=velocity))[1] == 0
    cleaned, problems = clean_gps(_fixes(spiky[:, 0], spiky[:, 1], velocity_mps=velocity), "gps.csv")
    assert len(cleaned) == 147 and len(problems) == 1 and "dropped 3 GPS fixes" in problems[0]


def test_speeds_that_are_no_doppler_fall_back_to_the_neighbours_steps() -> None:
    # a logger that writes km/h into speed_mps: every step misses its "reported" motion by 13 m
    clean, velocity = _ride(120, seed=4)
    noisy = clean.copy()
    noisy[20:28] += [10.6, 10.6]
    offsets, n = gps_bursts(_fixes(noisy[:, 0], noisy[:, 1], velocity_mps=3.6 * velocity))
    assert n == 1 and np.abs(offsets[20:28] - [10.6, 10.6]).max() < 1.0 and not offsets[28:].any()


def test_a_short_recording_keeps_its_own_fixes_beside_a_stray() -> None:
    # both parts are small: the larger is the recording, however short
    times = np.array([0.0, 1.0, 1e5, 1e5 + 1, 1e5 + 2])
    gps = pd.DataFrame({"time_s": times, "lat": LAT0, "lon": LON0 + np.arange(5) * 1e-5})
    cleaned, problems = clean_gps(gps, "gps.csv")
    assert cleaned["time_s"].tolist() == [1e5, 1e5 + 1, 1e5 + 2]
    assert any("dropped 2 GPS rows more than 12 h" in p for p in problems)
