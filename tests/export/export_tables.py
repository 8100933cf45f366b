"""A tiny tour built in code (six 64×48 frames along a straight street) and hand-made stage outputs."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import geopandas as gpd
import numpy as np
import pandas as pd
from shapely.geometry import Point

from geosigns.records import CRS, DETECTION_COLUMNS, Camera, Tour

T0_S = 1_700_000_000.0


@dataclass(frozen=True)
class Tables:
    tour: Tour
    decisions: pd.DataFrame
    detections: pd.DataFrame
    observations: gpd.GeoDataFrame
    signs: gpd.GeoDataFrame


def make_tables(root: Path, n_frames: int = 6) -> Tables:
    images = root / "images"
    images.mkdir(parents=True)
    rng = np.random.default_rng(0)
    files = []
    for i in range(n_frames):
        name = f"f{i:03d}.jpg"
        ok, jpeg = cv2.imencode(".jpg", rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
        assert ok
        (images / name).write_bytes(jpeg.tobytes())
        files.append(name)
    times = T0_S + np.arange(n_frames, dtype=float)
    lat = 52.5 + 0.00005 * np.arange(n_frames)  # ~5.6 m per frame, riding north
    frames = pd.DataFrame(
        {
            "file": files,
            "time_s": times,
            "lat": lat,
            "lon": np.full(n_frames, 13.4),
            "speed_mps": np.full(n_frames, 5.5),
            "heading_deg": np.zeros(n_frames),
            "gps_accuracy_m": np.full(n_frames, 4.0),
        }
    )
    gps = frames[["time_s", "lat", "lon", "speed_mps"]].assign(accuracy_m=4.0)
    accel_t = T0_S + np.arange(0, n_frames, 0.1)
    accel = pd.DataFrame({"time_s": accel_t, "x": 0.1, "y": 0.2, "z": 9.81 + 0.3 * np.sin(accel_t)})
    tour = Tour(
        root=root,
        frames=frames,
        gps=gps,
        camera=Camera(hfov_deg=60.0, image_width_px=64, image_height_px=48, source="test"),
        accelerometer=accel,
    )
    keep = np.arange(n_frames) % 2 == 0
    decisions = pd.DataFrame(
        {"file": files, "time_s": times, "keep": keep, "reasons": np.where(keep, "speed_drop", "")}
    )
    detections = pd.DataFrame(
        [[files[0], "DE:240", 0.9, 10, 10, 20, 20], [files[2], "DE:240", 0.8, 12, 11, 24, 23]],
        columns=list(DETECTION_COLUMNS),
    )
    observations = gpd.GeoDataFrame(
        {
            "traffic_sign": ["DE:240", "DE:240"],
            "distance_m": [12.0, 7.0],
            "bearing_deg": [5.0, 8.0],
            "file": [files[0], files[2]],
            "score": [0.9, 0.8],
            "camera_lat": [lat[0], lat[2]],
            "camera_lon": [13.4, 13.4],
        },
        geometry=[Point(13.40002, 52.5001), Point(13.40002, 52.50011)],
        crs=CRS,
    )
    signs = gpd.GeoDataFrame(
        {
            "traffic_sign": ["DE:240", "DE:239,DE:1022-10"],
            "direction": [179.6, 359.7],
            "accuracy_m": [2.5, 6.0],
            "score": [0.85, 0.7],
            "n_observations": [2, 1],
        },
        geometry=[Point(13.40002, 52.50011), Point(13.39990, 52.5002)],
        crs=CRS,
    )
    return Tables(tour, decisions, detections, observations, signs)
