"""Phone-like sensors: time-correlated GPS error, IMU that follows the motion."""

from __future__ import annotations

import numpy as np
import pytest

from geosigns.geometry import LocalFrame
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
