"""The canonical tour files: tour.toml, gps.csv and the time,x,y,z sensor CSVs (docs/tour-format.md)."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import pandas as pd

from geosigns.config import Config
from geosigns.errors import TourFormatError
from geosigns.geometry import ACCURACY_KINDS
from geosigns.ingest.tables import numeric, present, read_csv_table
from geosigns.ingest.timeparse import parse_times

GPS_OPTIONAL = ("altitude_m", "speed_mps", "bearing_deg", "accuracy_m")
SENSOR_FILES = {
    "accelerometer": "accelerometer.csv",
    "gyroscope": "gyroscope.csv",
    "magnetometer": "magnetometer.csv",
}
TOUR_TABLES = {"camera", "time", "mount", "gps"}  # plus the stage tables of geosigns.config.Config
TIME_KEYS = {"camera_offset_s"}
MOUNT_KEYS = {"heading_offset_deg"}
GPS_KEYS = {"accuracy_kind"}


def read_tour_toml(tour_dir: Path) -> dict[str, Any]:
    """tour.toml as a dict ({} when absent); unknown tables and keys of the tour's own tables are errors."""
    path = tour_dir / "tour.toml"
    if not present(path):
        return {}
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise TourFormatError(f"{path} is not valid TOML ({exc})") from exc
    known = TOUR_TABLES | {f.name for f in dataclasses.fields(Config)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise TourFormatError(
            f"tour.toml: unknown table(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}"
        )
    for name, keys in (("time", TIME_KEYS), ("mount", MOUNT_KEYS)):
        table = data.get(name, {})
        if not isinstance(table, dict) or set(table) - keys:
            raise TourFormatError(f"tour.toml: [{name}] may only hold {', '.join(sorted(keys))}")
        for key, value in table.items():
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise TourFormatError(f"tour.toml: [{name}] {key} must be a finite number, got {value!r}")
    if not isinstance(data.get("camera", {}), dict):
        raise TourFormatError("tour.toml: [camera] must be a table of key = value")
    gps = data.get("gps", {})
    if not isinstance(gps, dict) or set(gps) - GPS_KEYS:
        raise TourFormatError(f"tour.toml: [gps] may only hold {', '.join(sorted(GPS_KEYS))}")
    kind = gps.get("accuracy_kind", "radius68")
    if not isinstance(kind, str) or kind not in ACCURACY_KINDS:
        raise TourFormatError(
            f"tour.toml: [gps] accuracy_kind = {gps['accuracy_kind']!r}: expected one of "
            f"{', '.join(repr(k) for k in ACCURACY_KINDS)} (what the GPS source's accuracy figure states)"
        )
    return data


def read_gps_csv(path: Path) -> tuple[pd.DataFrame, list[str]]:
    """gps.csv as floats: time_s, lat, lon and the optional columns present (NaN = unknown), and what was
    not a number in an optional column (read as unknown: said, as a blank is not)."""
    table = read_csv_table(path, ("time", "lat", "lon"), GPS_OPTIONAL)
    gps = pd.DataFrame({"time_s": parse_times(table["time"], f"{path.name} column 'time'")})
    problems = []
    for column in ("lat", "lon", *GPS_OPTIONAL):
        if column not in table:
            continue
        gps[column] = numeric(table[column]).to_numpy()
        if column in GPS_OPTIONAL:  # lat/lon that are no numbers drop their rows, reported by clean_gps
            text = table[column].astype("string").str.strip()
            words = text.notna() & (text != "") & gps[column].isna().to_numpy()
            if words.any():
                problems.append(
                    f"{path.name}: {int(words.sum())} {column} value(s) are no numbers (e.g. "
                    f"{text[words].iloc[0]!r}): read as unknown"
                )
    return gps, problems


def read_sensor_csv(path: Path) -> pd.DataFrame:
    """A time,x,y,z sensor file as floats: time_s, x, y, z."""
    table = read_csv_table(path, ("time", "x", "y", "z"))
    series = pd.DataFrame({"time_s": parse_times(table["time"], f"{path.name} column 'time'")})
    for axis in "xyz":
        series[axis] = numeric(table[axis]).to_numpy()
    return series


def read_sensor_csvs(tour_dir: Path) -> dict[str, pd.DataFrame]:
    """The sensor CSVs present in the tour folder, by name (accelerometer, gyroscope, magnetometer)."""
    return {
        name: read_sensor_csv(tour_dir / file)
        for name, file in SENSOR_FILES.items()
        if present(tour_dir / file)
    }
