"""The camera's horizontal angle of view, from the most trustworthy source available.

Order: tour.toml ``[camera] hfov_deg``; tour.toml focal_length_mm + sensor_width_mm; EXIF
FocalLengthIn35mmFilm (hfov = 2·atan(36 / (2·f35)), the 36 mm width of a full frame); EXIF FocalLength
with the sensor width of a known camera model; else DEFAULT_HFOV_DEG. ``Camera.source`` names the one used.
A portrait frame (narrower than tall) sees across the short side: 36 mm × its width / height.
"""

from __future__ import annotations

import math
from typing import Any

from geosigns.errors import TourFormatError
from geosigns.geometry import angle_of_view_deg
from geosigns.ingest.exif import JpegInfo
from geosigns.records import Camera

FULL_FRAME_WIDTH_MM = 36.0
# A typical phone main camera (26 mm full-frame equivalent) when nothing else is known.
DEFAULT_FOCAL_LENGTH_35MM = 26.0
DEFAULT_HFOV_DEG = angle_of_view_deg(DEFAULT_FOCAL_LENGTH_35MM, FULL_FRAME_WIDTH_MM)
# Sensor widths (mm) of cameras that write FocalLength but not FocalLengthIn35mmFilm; keys: EXIF Model.
SENSOR_WIDTH_MM = {
    "coolpix p6000": 7.44,  # 1/1.7"
    "hero5 black": 6.17,  # 1/2.3"
    "hero6 black": 6.17,
    "hero7 black": 6.17,
    "hero8 black": 6.17,
    "fdr-x3000": 5.76,  # 1/2.5"
}
CAMERA_KEYS = frozenset(
    {"hfov_deg", "focal_length_mm", "sensor_width_mm", "image_width_px", "image_height_px"}
)


def hfov_from_focal_deg(focal_length_mm: float, sensor_width_mm: float) -> float:
    return angle_of_view_deg(focal_length_mm, sensor_width_mm)


def resolve_camera(
    table: dict[str, Any], exif: JpegInfo | None, image_size_px: tuple[int, int] | None
) -> Camera:
    """Camera from the tour.toml ``[camera]`` table, else the first frame's EXIF, else the default."""
    unknown = sorted(set(table) - CAMERA_KEYS)
    if unknown:
        raise TourFormatError(
            f"tour.toml: unknown key(s) {', '.join(unknown)} in [camera]; "
            f"known: {', '.join(sorted(CAMERA_KEYS))}"
        )
    values = {key: _positive(table, key) for key in table}
    width = int(values.get("image_width_px") or (image_size_px[0] if image_size_px else 0)) or None
    height = int(values.get("image_height_px") or (image_size_px[1] if image_size_px else 0)) or None
    size = {"image_width_px": width, "image_height_px": height}
    focal, sensor = values.get("focal_length_mm"), values.get("sensor_width_mm")
    if "hfov_deg" in values:
        return Camera(hfov_deg=values["hfov_deg"], source="tour.toml hfov_deg", **size)
    if focal and sensor:
        return Camera(
            hfov_from_focal_deg(focal, sensor),
            source="tour.toml focal_length_mm + sensor_width_mm",
            focal_length_mm=focal,
            sensor_width_mm=sensor,
            **size,
        )
    if focal or sensor:
        raise TourFormatError(
            "tour.toml: [camera] needs both focal_length_mm and sensor_width_mm, or hfov_deg"
        )
    # a frame held upright (portrait) sees across the sensor's short side: the 36 mm (or a model's
    # sensor width) is the long side, scaled by the frame's aspect
    across = width / height if width and height and width < height else 1.0
    if exif is not None and exif.focal_length_35mm:
        return Camera(
            hfov_from_focal_deg(exif.focal_length_35mm, FULL_FRAME_WIDTH_MM * across),
            source="EXIF FocalLengthIn35mmFilm",
            focal_length_mm=exif.focal_length_mm,
            **size,
        )
    sensor_mm = SENSOR_WIDTH_MM.get((exif.model or "").lower()) if exif is not None else None
    if exif is not None and exif.focal_length_mm and sensor_mm:
        return Camera(
            hfov_from_focal_deg(exif.focal_length_mm, sensor_mm * across),
            source=f"EXIF FocalLength + sensor width of {exif.model}",
            focal_length_mm=exif.focal_length_mm,
            sensor_width_mm=sensor_mm * across,
            **size,
        )
    return Camera(
        angle_of_view_deg(DEFAULT_FOCAL_LENGTH_35MM, FULL_FRAME_WIDTH_MM * across),
        source="default: 26 mm equivalent",
        **size,
    )


def _positive(table: dict[str, Any], key: str) -> float:
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < math.inf:
        raise TourFormatError(f"tour.toml: [camera] {key} must be a positive finite number, got {value!r}")
    if key in ("image_width_px", "image_height_px") and not float(value).is_integer():
        raise TourFormatError(f"tour.toml: [camera] {key} must be a whole number of pixels, got {value!r}")
    if key == "hfov_deg" and value >= 180:
        raise TourFormatError(f"tour.toml: [camera] hfov_deg must be below 180, got {value!r}")
    return float(value)
