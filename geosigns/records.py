"""The small typed records that cross stage boundaries.

Times are Unix epoch seconds (UTC, float) throughout: ingest converts every clock it reads.
Positions are WGS84 degrees (EPSG:4326). Units are in the field names.
Collections travel as (Geo)DataFrames with the columns in ``*_COLUMNS`` (DESIGN.md lists the rest).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

CRS = "EPSG:4326"


@dataclass(frozen=True)
class Camera:
    """Horizontal angle of view and image size; ``source`` says where the values came from."""

    hfov_deg: float
    image_width_px: int | None = None
    image_height_px: int | None = None
    source: str = "default"
    focal_length_mm: float | None = None
    sensor_width_mm: float | None = None


FRAME_COLUMNS = ("file", "time_s", "lat", "lon", "speed_mps", "heading_deg", "gps_accuracy_m")
DETECTION_COLUMNS = ("file", "class", "score", "x1", "y1", "x2", "y2")


@dataclass(frozen=True)
class Tour:
    """A recorded ride after ingest: per-frame table, raw sensor series, camera, problems found.

    ``frames``: DataFrame with FRAME_COLUMNS (one row per readable frame, sorted by time).
    ``gps``: DataFrame time_s, lat, lon, altitude_m, speed_mps, bearing_deg, accuracy_m (NaN where unknown;
    the radius holding 68 %, converted from the source's ``accuracy_kind``).
    ``accelerometer`` / ``gyroscope`` / ``magnetometer``: DataFrames time_s, x, y, z, or None.
    ``problems``: human-readable notes on what was skipped or repaired (reported, never silent).
    """

    root: Path
    frames: pd.DataFrame
    gps: pd.DataFrame
    camera: Camera
    accelerometer: pd.DataFrame | None = None
    gyroscope: pd.DataFrame | None = None
    magnetometer: pd.DataFrame | None = None
    source: str = "canonical"
    accuracy_kind: str = "radius68"  # what the source's accuracy figure stated (geometry.ACCURACY_KINDS)
    problems: tuple[str, ...] = ()
