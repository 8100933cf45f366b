"""Phone-like sensors: time-correlated GPS error, IMU that follows the motion."""

from __future__ import annotations

import numpy as np
import pytest

from geosigns.geometry import LocalFrame
from geosigns.ingest.track import clean_gps
from geosigns.simulate import SimulationConfig
from geosigns.simulate.sensors import simulate_gps, simulate_imu
from geosigns.simulate.trajectory import synthetic_trajectory

ORIGIN = LocalFrame(52.5, 13.4)


def test_gps_error_is_realistic() -> None:
    traj = synthetic_trajectory(np.random.default_rng(2), 6000.0, ORIGIN)
    t = np.arange(1.0, 5999.0)
    table, err, outliers = simulate_gps(traj, t, SimulationConfig(gps_sigma_m=3.0), np.random.default_rng(2))
    radial = np.hypot(err[:, 0], err[:, 1])
    assert np.sqrt(np.mean(radial[~outliers] ** 2)) == pytest.approx(3.0, rel=0.15)
    assert 0.008 < outliers.mean() < 0.025
    assert (radial[outliers] > 5.0).mean() > 0.9
    pairs = ~outliers[:-1] & ~outliers[1:]
    lag1 = np.corrcoef(err[:-1, 0][pairs], err[1:, 0][pairs])[0, 1]
    assert lag1 > 0.9  # i.i.d. noise would make fusion look far better than it is
    # the reported accuracy tracks the error's size loosely, like a phone's
    good = ~outliers
    assert np.corrcoef(table["accuracy_m"][good], radial[good])[0, 1] > 0.2
    assert 0.5 < (radial[good] <= table["accuracy_m"][good]).mean() < 0.85
    # the fixes are the true positions plus that error
    east, north = traj.frame.to_local(table["lon"].to_numpy(), table["lat"].to_numpy())
    true_e, true_n = traj.position(t)
    assert np.allclose(east - true_e, err[:, 0], atol=0.01)
    assert np.allclose(north - true_n, err[:, 1], atol=0.01)


def test_inertial_sensors_follow_the_motion() -> None:
    traj = synthetic_trajectory(np.random.default_rng(4), 120.0, ORIGIN)
    t = np.arange(1.0, 119.0, 0.1)
    acc, gyro, mag = simulate_imu(traj, t, np.random.default_rng(4))
    assert np.median(acc[:, 1]) == pytest.approx(9.81, abs=0.3)  # gravity on the phone's y axis
    turned_deg = np.degrees(np.sum(-gyro[:, 1]) * 0.1)
    true_turn_deg = np.degrees(traj.heading_samples_rad[1190] - traj.heading_samples_rad[10])
    assert turned_deg == pytest.approx(true_turn_deg, abs=8.0)
    compass = np.degrees(np.arctan2(-mag[:, 0], -mag[:, 2])) % 360
    diff = (compass - traj.heading_deg(t) + 180) % 360 - 180
    assert np.median(np.abs(diff)) < 3.0


def test_gps_bursts_add_to_the_same_errors_and_ingest_shifts_them_back() -> None:
    traj = synthetic_trajectory(np.random.default_rng(3), 1200.0, ORIGIN)
    t = np.arange(1.0, 1199.0)
    plain, plain_err, _ = simulate_gps(traj, t, SimulationConfig(), np.random.default_rng(3))
    cfg = SimulationConfig(gps_burst_rate=0.01, gps_burst_s=8.0, gps_burst_m=15.0)
    table, err, off = simulate_gps(traj, t, cfg, np.random.default_rng(3))
    extra = np.hypot(*(err - plain_err).T)
    bursts = extra > 1.0
    assert 0.04 < bursts.mean() < 0.15  # 1 % of the fixes start 8 s of them (some overlap)
    assert off[bursts].all() and table[["speed_mps", "accuracy_m"]].equals(plain[["speed_mps", "accuracy_m"]])
    fixes = table.assign(time_s=t)
    cleaned, problems = clean_gps(fixes, "gps.csv")
    assert any("bursts back onto the track" in p for p in problems)
    kept = np.isin(t, cleaned["time_s"].to_numpy())
    east, north = traj.frame.to_local(cleaned["lon"].to_numpy(), cleaned["lat"].to_numpy())
    true_e, true_n = traj.position(t[kept])
    left = np.hypot(east - true_e - plain_err[kept, 0], north - true_n - plain_err[kept, 1])
    assert np.median(left[bursts[kept]]) < 1.5  # each burst's fixes back where the phone's error had them
    assert (left[bursts[kept]] < 3.0).mean() > 0.9
