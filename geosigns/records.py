"""The small typed records that cross stage boundaries.

Times are Unix epoch seconds (UTC, float) throughout: ingest converts every clock it reads.
Positions are WGS84 degrees (EPSG:4326). Units are in the field names.
Collections travel as (Geo)DataFrames whose columns are these fields (see ``*_COLUMNS``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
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


@dataclass(frozen=True)
class Frame:
    """One camera frame after ingest: when and where it was taken, and where the camera looked."""

    file: str  # path relative to TOUR_DIR/images
    time_s: float
    lat: float
    lon: float
    speed_mps: float
    heading_deg: float  # compass heading of the camera axis, mount offset applied
    gps_accuracy_m: float  # NaN when the source reports none


@dataclass(frozen=True)
class Detection:
    """One box in one frame; ``traffic_sign`` is the catalogue code (e.g. ``DE:240``)."""

    file: str
    traffic_sign: str
    score: float
    bbox_xyxy: tuple[float, float, float, float]  # pixels of the original image


@dataclass(frozen=True)
class Observation:
    """A single-view estimate of a sign's position from one detection."""

    file: str
    traffic_sign: str
    score: float
    lat: float
    lon: float
    bearing_deg: float  # from the camera to the sign
    distance_m: float
    camera_lat: float
    camera_lon: float
    camera_heading_deg: float
    gps_accuracy_m: float
    time_s: float


@dataclass(frozen=True)
class MappedSign:
    """A physical sign estimated from one or more observations."""

    traffic_sign: str  # main sign and plates on one post, e.g. "DE:239,1022-10"
    lat: float
    lon: float
    direction_deg: float  # compass direction the sign faces (toward the approaching rider)
    accuracy_m: float  # ~68 % radius
    score: float
    n_observations: int
    observation_files: tuple[str, ...] = field(default_factory=tuple)


FRAME_COLUMNS = ("file", "time_s", "lat", "lon", "speed_mps", "heading_deg", "gps_accuracy_m")
DETECTION_COLUMNS = ("file", "class", "score", "x1", "y1", "x2", "y2")


@dataclass(frozen=True)
class Tour:
    """A recorded ride after ingest: per-frame table, raw sensor series, camera, problems found.

    ``frames``: DataFrame with FRAME_COLUMNS (one row per readable frame, sorted by time).
    ``gps``: DataFrame time_s, lat, lon, altitude_m, speed_mps, bearing_deg, accuracy_m (NaN where unknown).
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
    problems: tuple[str, ...] = ()
