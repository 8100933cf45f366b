"""Phone-like sensors from the true motion: GPS with Gauss–Markov error, accelerometer, gyroscope,
magnetometer (see docs/simulated-tours.md for the error model)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from geosigns.simulate.trajectory import Trajectory, gauss_markov

if TYPE_CHECKING:
    from geosigns.simulate.writer import SimulationConfig

GRAVITY_MPS2 = 9.81
EARTH_FIELD_UT = (18.5, 46.0)  # horizontal (to magnetic north), vertical (down) in Berlin


def simulate_gps(
    traj: Trajectory, t_s: np.ndarray, cfg: SimulationConfig, rng: np.random.Generator
) -> tuple[pd.DataFrame, np.ndarray, np.ndarray]:
    """GPS fixes at trajectory times ``t_s``: table (without time), true error (N, 2) m, outlier mask."""
    n = len(t_s)
    dt = cfg.gps_interval_s
    quality_sigma = 0.35  # log-sd of the slowly drifting error size; E[quality²] = 1 keeps sigma the RMS
    quality = np.exp(gauss_markov(rng, n, dt, quality_sigma, 4 * cfg.gps_tau_s) - quality_sigma**2)
    sigma_axis = cfg.gps_sigma_m / np.sqrt(2.0)
    err = np.column_stack([gauss_markov(rng, n, dt, sigma_axis, cfg.gps_tau_s, quality) for _ in range(2)])
    jumps = rng.random(n) < cfg.gps_outlier_rate
    angle = rng.uniform(0, 2 * np.pi, n)
    size = rng.uniform(*cfg.gps_outlier_m, n)
    err[jumps] += np.column_stack([np.sin(angle), np.cos(angle)])[jumps] * size[jumps, None]
    # a phone's accuracy is the 68 % radius of its error model: 1.51 sigma per axis for 2-D Gaussian error
    accuracy = np.maximum(1.0, 1.51 * sigma_axis * quality * np.exp(rng.normal(0.0, 0.2, n)))
    speed = np.maximum(0.0, traj.speed_mps(t_s) + rng.normal(0.0, cfg.gps_speed_sigma_mps, n))
    bearing = (
        traj.heading_deg(t_s)
        + np.degrees(rng.normal(0.0, 1.0, n) * cfg.gps_speed_sigma_mps / np.maximum(speed, 0.1))
    ) % 360
    bearing[speed < 1.0] = np.nan  # phones report no course at walking pace
    if cfg.gps_burst_rate:  # drawn last: a tour's other errors stay those of the tour without bursts
        bursts = burst_error_m(t_s, cfg.gps_burst_rate, cfg.gps_burst_s, cfg.gps_burst_m, rng)
        err += bursts
        jumps |= bursts.any(axis=1)
    east, north = traj.position(t_s)
    lon, lat = traj.frame.to_lonlat(east + err[:, 0], north + err[:, 1])
    table = pd.DataFrame(
        {
            "lat": np.round(lat, 8),
            "lon": np.round(lon, 8),
            "speed_mps": np.round(speed, 2),
            "bearing_deg": np.round(bearing, 1),
            "accuracy_m": np.round(accuracy, 1),
        }
    )
    return table, err, jumps


def burst_error_m(
    t_s: np.ndarray, rate: float, duration_s: float, offset_m: float, rng: np.random.Generator
) -> np.ndarray:
    """(N, 2) east/north error of multipath bursts: from a share ``rate`` of the fixes on, the fixes of
    the next ``duration_s`` sit ``offset_m`` off in a random direction (overlapping bursts add up)."""
    err = np.zeros((len(t_s), 2))
    for start in np.flatnonzero(rng.random(len(t_s)) < rate):
        angle = rng.uniform(0, 2 * np.pi)
        span = (t_s >= t_s[start]) & (t_s < t_s[start] + duration_s)
        err[span] += offset_m * np.array([np.sin(angle), np.cos(angle)])
    return err


def simulate_imu(
    traj: Trajectory, t_s: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Accelerometer (m/s²), gyroscope (rad/s), magnetometer (µT) as (N, 3) in the phone's axes."""
    n = len(t_s)
    speed = traj.speed_mps(t_s)
    yaw = traj.yaw_rate_rad_s(t_s)
    heading = np.radians(traj.heading_deg(t_s))
    vib = (0.3 + 0.1 * speed)[:, None] * rng.normal(0.0, 1.0, (n, 3))
    bump = np.zeros(n)
    dt = float(np.median(np.diff(t_s))) if n > 1 else 0.1
    for i in np.flatnonzero((rng.random(n) < dt / 20.0) & (speed > 1.0)):
        width = max(1, round(0.3 / dt))
        bump[i : i + width] += (
            rng.uniform(4.0, 12.0) * np.sin(np.linspace(0, np.pi, width + 2)[1:-1])[: n - i]
        )
    acc = (
        np.column_stack([speed * yaw, GRAVITY_MPS2 + bump, -traj.forward_accel_mps2(t_s) - 0.3 * bump]) + vib
    )
    gyro = np.column_stack([0.02 * bump, -yaw, 0.01 * bump]) + rng.normal(
        0.0, [0.03, 0.01, 0.03], (n, 3)
    )  # yaw is the quiet axis
    horizontal, vertical = EARTH_FIELD_UT
    mag = np.column_stack(
        [-horizontal * np.sin(heading), np.full(n, -vertical), -horizontal * np.cos(heading)]
    ) + rng.normal(0.0, 0.5, (n, 3))
    return acc, gyro, mag
