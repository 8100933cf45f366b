"""Tiny hand-built tours for localization tests: a straight ride past signs, true pinhole boxes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from geosigns.localize.project import GEOD
from geosigns.records import Camera

CAMERA = Camera(hfov_deg=60.0, image_width_px=1280, image_height_px=720)
START_LAT, START_LON = 52.5, 13.4


@dataclass(frozen=True)
class TrueSign:
    code: str
    along_m: float  # along the road from the start
    right_m: float  # to the right of the rider
    width_m: float = 0.6
    height_m: float = 0.6  # the catalogue's: 0.45 for plates
    top_m: float = 0.0  # vertical offset of the face (plates hang lower)
    above_m: float = 1.6  # the main face's top edge above the camera


def ride(
    signs: list[TrueSign],
    length_m: float = 200.0,
    speed_mps: float = 5.0,
    heading_deg: float = 90.0,
    gps_offset_m: tuple[float, float] = (0.0, 0.0),
    gps_accuracy_m: float = 3.0,
    max_range_m: float = 40.0,
    prefix: str = "f",
    start: tuple[float, float] = (START_LAT, START_LON),
    pitch_deg: float = 0.0,
    start_time_s: float = 1.7e9,
) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """(frames, detections, truth) of a straight ride at 1 fps; ``gps_offset_m`` = (east, north) error;
    the camera tilted up by ``pitch_deg``."""
    n = int(length_m / speed_mps)
    along = np.arange(n) * speed_mps
    lon, lat, _ = GEOD.fwd(np.full(n, start[1]), np.full(n, start[0]), np.full(n, heading_deg), along)
    lon_obs, lat_obs = _shift(np.asarray(lon), np.asarray(lat), gps_offset_m)
    files = [f"{prefix}{i:04d}.jpg" for i in range(n)]
    frames = pd.DataFrame(
        {
            "file": files,
            "time_s": start_time_s + np.arange(n, dtype=float),
            "lat": lat_obs,
            "lon": lon_obs,
            "speed_mps": speed_mps,
            "heading_deg": heading_deg,
            "gps_accuracy_m": gps_accuracy_m,
        }
    )
    focal_px = CAMERA.image_width_px / (2 * np.tan(np.radians(CAMERA.hfov_deg) / 2))  # type: ignore[operator]
    rows = []
    for i in range(n):
        for sign in signs:
            depth = sign.along_m - along[i]
            if not 3.0 < depth < max_range_m:
                continue
            xc = CAMERA.image_width_px / 2 + focal_px * sign.right_m / depth  # type: ignore[operator]
            half_w = focal_px * sign.width_m / depth / 2
            if not half_w < xc < CAMERA.image_width_px - half_w:  # type: ignore[operator]
                continue
            top, bottom = sign.above_m - sign.top_m, sign.above_m - sign.top_m - sign.height_m
            y1, y2 = (
                CAMERA.image_height_px / 2  # type: ignore[operator]
                - focal_px * np.tan(np.arctan(edge / depth) - np.radians(pitch_deg))
                for edge in (top, bottom)
            )
            rows.append((files[i], sign.code, 0.9, xc - half_w, y1, xc + half_w, y2))
    detections = pd.DataFrame(rows, columns=["file", "class", "score", "x1", "y1", "x2", "y2"])
    truth_lon, truth_lat = [], []
    for sign in signs:
        lo, la, _ = GEOD.fwd(start[1], start[0], heading_deg, sign.along_m)
        lo, la, _ = GEOD.fwd(lo, la, heading_deg + 90.0, sign.right_m)
        truth_lon.append(lo)
        truth_lat.append(la)
    truth = pd.DataFrame({"code": [s.code for s in signs], "lat": truth_lat, "lon": truth_lon})
    return frames, detections, truth


def _shift(lon: np.ndarray, lat: np.ndarray, offset_m: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    east, north = offset_m
    dist = float(np.hypot(east, north))
    if dist == 0:
        return lon, lat
    az = float(np.degrees(np.arctan2(east, north)))
    lon2, lat2, _ = GEOD.fwd(lon, lat, np.full(len(lon), az), np.full(len(lon), dist))
    return np.asarray(lon2), np.asarray(lat2)
