"""SimRa ride files (simra-project): GPS, accelerometer and gyroscope of a phone-recorded ride.

Layout: a ``<appVersion>#<fileVersion>`` line, the incidents CSV, a line of ``=``, another version line,
then the ride CSV ``lat,lon,X,Y,Z,timeStamp,acc,a,b,c[,...]``. ``lat,lon`` (and ``acc``, the accuracy
radius in m) are filled only on GPS rows (~every 3 s); X,Y,Z (m/s², gravity included) and a,b,c (rad/s)
on every row; timeStamp is epoch ms. Some app versions write a,b,c as zeros: then there is no gyroscope.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from geosigns.errors import TourFormatError
from geosigns.ingest.tables import numeric
from geosigns.ingest.timeparse import epoch_from_numbers

VERSION_LINE = re.compile(r"^\d+#\d+(#\d+)?$")
SEPARATOR = re.compile(r"^=+$")
RIDE_COLUMNS = ("lat", "lon", "x", "y", "z", "timestamp", "acc", "a", "b", "c")


@dataclass(frozen=True)
class SimraRide:
    gps: pd.DataFrame  # time_s, lat, lon, accuracy_m
    accelerometer: pd.DataFrame  # time_s, x, y, z
    gyroscope: pd.DataFrame | None
    problems: tuple[str, ...]


def is_simra_file(path: Path) -> bool:
    """A SimRa ride file starts with its version line, e.g. ``72#1``."""
    try:
        with path.open("rb") as fh:
            first = fh.readline(64).decode("ascii", errors="replace").strip()
    except OSError:
        return False
    return bool(VERSION_LINE.match(first))


def read_simra(path: Path) -> SimraRide:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TourFormatError(f"{path.name}: cannot read the SimRa ride file ({exc})") from exc
    lines = text.splitlines()
    separator = next((i for i, line in enumerate(lines) if SEPARATOR.match(line.strip())), None)
    if separator is None or separator + 2 >= len(lines):
        raise TourFormatError(
            f"{path.name}: not a complete SimRa ride file (no '=====' line followed by the ride CSV)"
        )
    problems = []
    body = lines[separator + 2 :]
    if not text.endswith("\n") and len(body) > 1:
        problems.append(f"{path.name}: the file ends mid-line (cut off?); ignored its last, partial row")
        body = body[:-1]
    try:
        raw = pd.read_csv(io.StringIO("\n".join(body)), dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise TourFormatError(f"{path.name}: unreadable SimRa ride CSV ({exc})") from exc
    raw.columns = [c.strip().lower() for c in raw.columns]
    missing = [c for c in RIDE_COLUMNS if c not in raw.columns]
    if missing:
        raise TourFormatError(f"{path.name}: SimRa ride CSV lacks column {missing[0]!r}")
    ride = pd.DataFrame({c: numeric(raw[c].replace("", pd.NA)) for c in RIDE_COLUMNS})
    ride["time_s"] = epoch_from_numbers(ride["timestamp"].to_numpy())

    has_position = (raw["lat"].str.strip() != "") | (raw["lon"].str.strip() != "")
    gps = ride.loc[has_position, ["time_s", "lat", "lon", "acc"]].rename(columns={"acc": "accuracy_m"})
    accelerometer = ride[["time_s", "x", "y", "z"]]
    gyroscope = ride[["time_s", "a", "b", "c"]].set_axis(["time_s", "x", "y", "z"], axis=1)
    if np.nan_to_num(gyroscope[["x", "y", "z"]].to_numpy()).any():
        gyro: pd.DataFrame | None = gyroscope
    else:
        gyro = None
        problems.append(f"{path.name}: gyroscope columns a,b,c are all zero (app version); no gyroscope")
    return SimraRide(gps.reset_index(drop=True), accelerometer, gyro, tuple(problems))
