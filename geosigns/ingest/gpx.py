"""A GPX 1.0/1.1 track as the GPS source: track points (else route points) with a time.

Read per point: lat, lon, ele, time, and where present speed (m/s; GPX 1.0 <speed> or a Garmin
TrackPointExtension <speed>), course (GPX 1.0 <course> or extension <course>, degrees) and hdop
(accuracy ≈ hdop x 5 m, as for EXIF DOP).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd

from geosigns.errors import TourFormatError
from geosigns.ingest.exif import DOP_TO_ACCURACY_M
from geosigns.ingest.timeparse import parse_times


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _child_text(point: ET.Element, name: str) -> str | None:
    """Text of the first descendant called ``name`` in any namespace (extensions nest them)."""
    for element in point.iter():
        if element is not point and _local(element.tag) == name and element.text:
            return element.text.strip()
    return None


def _float(text: str | None) -> float:
    try:
        return float(text) if text is not None else np.nan
    except ValueError:
        return np.nan


def read_gpx(path: Path) -> pd.DataFrame:
    """GPS rows (time_s, lat, lon, altitude_m, speed_mps, bearing_deg, accuracy_m) of a GPX file."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise TourFormatError(f"{path.name}: not a readable GPX file ({exc})") from exc
    points = [e for e in root.iter() if _local(e.tag) == "trkpt"] or [
        e for e in root.iter() if _local(e.tag) == "rtept"
    ]
    if not points:
        raise TourFormatError(f"{path.name}: the GPX file has no track or route points")
    hdop = np.array([_float(_child_text(p, "hdop")) for p in points])
    gps = pd.DataFrame(
        {
            "time_s": parse_times(
                pd.Series([_child_text(p, "time") for p in points], dtype="string"), f"{path.name} <time>"
            ),
            "lat": [_float(p.get("lat")) for p in points],
            "lon": [_float(p.get("lon")) for p in points],
            "altitude_m": [_float(_child_text(p, "ele")) for p in points],
            "speed_mps": [_float(_child_text(p, "speed")) for p in points],
            "bearing_deg": [_float(_child_text(p, "course")) for p in points],
            "accuracy_m": hdop * DOP_TO_ACCURACY_M,
        }
    )
    if gps["time_s"].isna().all():
        raise TourFormatError(f"{path.name}: no GPX point has a <time>; frames cannot be placed on the track")
    return gps
