"""Map layers built from a tour's tables: the ride as a line and the frames as points.

Both carry an ISO 8601 ``time`` column besides ``time_s`` so that QGIS' temporal controller can
play the ride back.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from geosigns.geometry import iso_utc_ms_series
from geosigns.records import CRS

if TYPE_CHECKING:
    import geopandas as gpd

    from geosigns.records import Tour


def track_layer(tours: dict[str, Tour]) -> gpd.GeoDataFrame:
    """One LineString per tour, from its GPS fixes (its frames where GPS has fewer than two fixes)."""
    import geopandas as gpd
    from pyproj import Geod
    from shapely.geometry import LineString

    geod = Geod(ellps="WGS84")
    rows, lines = [], []
    for name, tour in tours.items():
        points = _fixes(tour)
        if len(points) < 2:
            continue
        line = LineString(points[["lon", "lat"]].to_numpy())
        rows.append(
            {
                "tour": name,
                "start_time": iso_utc_ms_series(points["time_s"].iloc[[0]]).iloc[0],
                "end_time": iso_utc_ms_series(points["time_s"].iloc[[-1]]).iloc[0],
                "duration_s": float(points["time_s"].iloc[-1] - points["time_s"].iloc[0]),
                "length_m": float(geod.geometry_length(line)),
                "n_fixes": len(points),
            }
        )
        lines.append(line)
    columns = ["tour", "start_time", "end_time", "duration_s", "length_m", "n_fixes"]
    return gpd.GeoDataFrame(pd.DataFrame(rows, columns=columns), geometry=lines, crs=CRS)


def frames_layer(
    tours: dict[str, Tour],
    decisions: dict[str, pd.DataFrame],
    detections: dict[str, pd.DataFrame],
) -> gpd.GeoDataFrame:
    """Every frame as a point with the filter's verdict and how many boxes the detector found in it."""
    import geopandas as gpd

    parts = []
    for name, tour in tours.items():
        frames = tour.frames.copy()
        verdict = decisions.get(name)
        if verdict is not None and len(verdict):
            frames = frames.merge(verdict[["file", "keep", "reasons"]], on="file", how="left")
        else:
            frames["keep"], frames["reasons"] = np.nan, ""
        frames["keep"] = frames["keep"].astype("boolean").fillna(False).astype(bool)
        frames["reasons"] = frames["reasons"].fillna("").astype(str)
        boxes = detections.get(name)
        counts = boxes.groupby("file").size() if boxes is not None and len(boxes) else pd.Series(dtype=int)
        frames["n_detections"] = frames["file"].map(counts).fillna(0).astype(int)
        frames.insert(0, "tour", name)
        parts.append(frames)
    table = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=["tour", "file", "time_s"])
    table = table[table["lat"].notna() & table["lon"].notna()] if len(table) else table
    table = table.assign(time=iso_utc_ms_series(table["time_s"]) if len(table) else pd.Series(dtype=str))
    geometry = gpd.points_from_xy(table.get("lon", []), table.get("lat", []))
    return gpd.GeoDataFrame(table.reset_index(drop=True), geometry=geometry, crs=CRS)


def _fixes(tour: Tour) -> pd.DataFrame:
    for table in (tour.gps, tour.frames):
        if table is not None and {"time_s", "lat", "lon"} <= set(table.columns):
            points = table[["time_s", "lat", "lon"]].dropna().sort_values("time_s")
            if len(points) >= 2:
                return points
    return pd.DataFrame(columns=["time_s", "lat", "lon"])
