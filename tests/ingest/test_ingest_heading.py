from pathlib import Path

import numpy as np
import pytest
from tour_folders import LAT0, LON0, M_PER_DEG_LAT, T0_S, write_gps, write_tour

from geosigns.ingest import load_tour
from geosigns.ingest.heading import heading_series, interp_circular_deg


def test_heading_is_held_below_the_speed_threshold() -> None:
    course = np.array([80.0, 90.0, 200.0, 10.0, 300.0, 0.0, 5.0])
    speed = np.array([4.0, 4.0, 0.2, 0.3, 0.1, 3.0, 3.0])
    np.testing.assert_allclose(heading_series(course, speed), [80, 90, 90, 90, 90, 0, 5])


def test_heading_before_the_first_movement_takes_the_first_moving_course() -> None:
    held = heading_series(np.array([10.0, 200.0, 45.0]), np.array([0.0, 0.5, 2.0]))
    np.testing.assert_allclose(held, [45, 45, 45])


def test_heading_of_a_rider_who_never_moves_is_unknown() -> None:
    assert np.isnan(heading_series(np.array([1.0, 2.0]), np.array([0.1, 0.2]))).all()


def test_circular_interpolation_takes_the_short_arc() -> None:
    result = interp_circular_deg(np.array([0.5, 0.25]), np.array([0.0, 1.0]), np.array([350.0, 10.0]))
    assert result[0] == pytest.approx(0.0, abs=1e-9) or result[0] == pytest.approx(360.0)
    assert result[1] == pytest.approx(355.0, abs=0.1)


def test_stop_with_gps_jitter_keeps_the_heading_steady(tmp_path: Path) -> None:
    """East for 20 s, a 20 s stop with 2 m jitter, then north: no heading jumps during the stop."""
    write_tour(tmp_path, n_frames=58)
    rng = np.random.default_rng(0)
    t = T0_S + np.arange(60.0)
    east_m = np.minimum(t - T0_S, 20.0) * 5.0
    north_m = np.clip(t - T0_S - 40.0, 0.0, None) * 5.0
    stopped = (t - T0_S > 20) & (t - T0_S < 40)
    east_m[stopped] += rng.normal(0, 2.0, stopped.sum())
    north_m[stopped] += rng.normal(0, 2.0, stopped.sum())
    lat = LAT0 + north_m / M_PER_DEG_LAT
    lon = LON0 + east_m / (M_PER_DEG_LAT * np.cos(np.radians(LAT0)))
    write_gps(tmp_path, t, lat, lon)
    frames = load_tour(tmp_path).frames
    rel = frames["time_s"] - T0_S
    during_stop = frames["heading_deg"][(rel > 26) & (rel < 34)]
    assert during_stop.max() - during_stop.min() < 1.0
    assert abs(during_stop.mean() - 90.0) < 15.0
    np.testing.assert_allclose(frames["heading_deg"][rel < 15], 90.0, atol=1.0)
    late = frames["heading_deg"][rel > 50].to_numpy()
    assert np.all(np.minimum(late, 360 - late) < 1.0)  # north
    np.testing.assert_allclose(frames["speed_mps"][(rel > 50) & (rel < 55)], 5.0, atol=0.1)
