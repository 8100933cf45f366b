"""Synthetic tours for the filter: a speed profile and an accelerometer trace, frames at 1 fps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from geosigns.records import Camera, Tour

T0_S = 1_700_000_000.0
DURATION_S = 120


def speed_profile_mps(t_rel_s: np.ndarray) -> np.ndarray:
    """5 m/s, braking at 1 m/s² from 40 s to 44 s, stopped until 50 s, back to 5 m/s at 55 s."""
    return np.interp(t_rel_s, [0, 40, 44, 50, 55, DURATION_S], [5, 5, 1, 1, 5, 5])


def make_tour(bump_at_s: float | None = 90.0, accelerometer: bool = True) -> Tour:
    gps_t = np.arange(0, DURATION_S + 1, 1.0)
    speed = speed_profile_mps(gps_t)
    east_m = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) / 2)])
    gps = pd.DataFrame(
        {
            "time_s": T0_S + gps_t,
            "lat": np.full(len(gps_t), 52.5),
            "lon": 13.4 + east_m / 67_700,
            "speed_mps": speed,
        }
    )
    frame_t = np.arange(0.5, DURATION_S, 1.0)
    frames = pd.DataFrame(
        {
            "file": [f"f{i:03d}.jpg" for i in range(len(frame_t))],
            "time_s": T0_S + frame_t,
            "lat": 52.5,
            "lon": np.interp(frame_t, gps_t, gps["lon"]),
            "speed_mps": speed_profile_mps(frame_t),
            "heading_deg": 90.0,
            "gps_accuracy_m": 4.0,
        }
    )
    acc = None
    if accelerometer:
        rng = np.random.default_rng(0)
        acc_t = np.arange(0, DURATION_S, 0.1)
        shake = rng.normal(0, 0.3, (len(acc_t), 3))
        if bump_at_s is not None:
            near = np.abs(acc_t - bump_at_s) < 0.5
            shake[near] += rng.normal(0, 3.0, (int(near.sum()), 3))
        shake[:, 2] += 9.81
        acc = pd.DataFrame({"time_s": T0_S + acc_t, "x": shake[:, 0], "y": shake[:, 1], "z": shake[:, 2]})
    return Tour(root=Path("synthetic"), frames=frames, gps=gps, camera=Camera(60.0), accelerometer=acc)
