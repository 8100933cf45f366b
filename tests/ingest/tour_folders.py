"""Small canonical tour folders written in code: a rider going east at a steady speed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from jpegs import plain_jpeg, write

T0_S = 1_700_000_000.0
LAT0, LON0 = 52.5, 13.4
M_PER_DEG_LAT = 6_371_008.8 * np.pi / 180


def east_lon(distance_m: float | np.ndarray) -> float | np.ndarray:
    return LON0 + distance_m / (M_PER_DEG_LAT * np.cos(np.radians(LAT0)))


def write_gps(root: Path, times_s: np.ndarray, lat: np.ndarray, lon: np.ndarray, extra: str = "") -> None:
    header = "time,lat,lon" + ("," + extra if extra else "")
    rows = [header] + [f"{t:.3f},{a:.8f},{o:.8f}" for t, a, o in zip(times_s, lat, lon, strict=True)]
    if extra:
        rows = [header] + [f"{row},4.0" for row in rows[1:]]
    (root / "gps.csv").write_text("\n".join(rows) + "\n")


def write_tour(
    root: Path,
    *,
    n_frames: int = 20,
    speed_mps: float = 5.0,
    frames_csv: bool = True,
    accuracy: bool = True,
    toml: str | None = None,
) -> Path:
    """GPS at 1 Hz over n_frames + 2 s, frames at T0 + 0.5 + i, accelerometer at 10 Hz (gravity on z)."""
    root.mkdir(parents=True, exist_ok=True)
    gps_t = T0_S + np.arange(n_frames + 2, dtype=float)
    write_gps(
        root,
        gps_t,
        np.full(len(gps_t), LAT0),
        east_lon(speed_mps * (gps_t - T0_S)),
        "accuracy_m" if accuracy else "",
    )
    acc_t = T0_S + np.arange(0, n_frames + 2, 0.1)
    rows = ["time,x,y,z"] + [f"{t:.3f},0.1,0.2,9.81" for t in acc_t]
    (root / "accelerometer.csv").write_text("\n".join(rows) + "\n")
    image = plain_jpeg()
    names = [f"frame_{i:03d}.jpg" for i in range(n_frames)]
    for name in names:
        write(root / "images" / name, image)
    if frames_csv:
        lines = ["file,time"] + [f"{n},{T0_S + 0.5 + i:.3f}" for i, n in enumerate(names)]
        (root / "frames.csv").write_text("\n".join(lines) + "\n")
    if toml is not None:
        (root / "tour.toml").write_text(toml)
    return root
