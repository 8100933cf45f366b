"""Ingest: a tour folder in any supported layout → a Tour (docs/tour-format.md).

The GPS source is chosen in this order: ``gps.csv`` (canonical), a SimRa ride file at the top of the
folder (recognised by its ``<appVersion>#<fileVersion>`` first line), a single ``*.gpx`` file, and last
the EXIF GPS tags of the frames themselves.
"""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

from geosigns.config import Config
from geosigns.errors import TourFormatError
from geosigns.geometry import ACCURACY_KINDS, iso_utc
from geosigns.ingest.camera import resolve_camera
from geosigns.ingest.canonical import read_gps_csv, read_sensor_csvs, read_tour_toml
from geosigns.ingest.exif import read_jpeg
from geosigns.ingest.frames import FrameSet, place_frames, read_frames
from geosigns.ingest.gpx import read_gpx
from geosigns.ingest.heading import aid_frame_headings
from geosigns.ingest.simra import is_simra_file, read_simra
from geosigns.ingest.tables import present
from geosigns.ingest.track import clean_gps, clean_sensor
from geosigns.records import Tour

log = logging.getLogger(__name__)
__all__ = ["load_tour", "load_tour_config"]


def load_tour(tour_dir: Path) -> Tour:
    """Read, clean and align one tour; every repair or skip is listed in ``Tour.problems``."""
    tour_dir = Path(tour_dir)
    if not tour_dir.is_dir():
        raise TourFormatError(f"tour folder {tour_dir} does not exist")
    settings = read_tour_toml(tour_dir)
    source, source_name, gps_raw, sensors, problems = _gps_source(tour_dir)
    frameset = read_frames(
        tour_dir, float(settings.get("time", {}).get("camera_offset_s", 0.0)), need_exif=source == "exif"
    )
    problems += frameset.problems
    frameset, more = _one_frame_size(frameset, tour_dir / "images")
    problems += more
    if gps_raw is None:
        gps_raw = _gps_from_exif(frameset)
    accuracy_kind = str(settings.get("gps", {}).get("accuracy_kind", "radius68"))
    gps_raw = _as_radius68(gps_raw, accuracy_kind, source)
    gps, more = clean_gps(gps_raw, source_name)
    problems += more
    cleaned: dict[str, pd.DataFrame | None] = {}
    for name, series in sensors.items():
        label = f"{source_name} ({name})" if source == "simra" else f"{name}.csv"
        cleaned[name], more = clean_sensor(series, label)
        problems += more
        cleaned[name], more = _over_the_frames(cleaned[name], frameset.frames["time_s"].to_numpy(), label)
        problems += more
    heading_offset_deg = float(settings.get("mount", {}).get("heading_offset_deg", 0.0))
    frames, more = place_frames(frameset.frames, gps, heading_offset_deg)
    problems += more
    frames, more = aid_frame_headings(
        frames, gps, cleaned.get("gyroscope"), cleaned.get("accelerometer"), heading_offset_deg
    )
    problems += more
    first = frameset.camera_info
    camera = resolve_camera(settings.get("camera", {}), first, (first.width_px, first.height_px))
    stated = (camera.image_width_px, camera.image_height_px)
    if (first.width_px, first.height_px) != (0, 0) and stated != (first.width_px, first.height_px):
        problems.append(
            f"tour.toml [camera] gives {stated[0]}×{stated[1]} px, the frames are {first.width_px}×"
            f"{first.height_px} px: boxes and angles use tour.toml's (remove it to use the frames' size)"
        )
    for line in problems:
        log.info("%s: %s", tour_dir.name, line)
    return Tour(
        root=tour_dir,
        frames=frames,
        gps=gps,
        camera=camera,
        accelerometer=cleaned.get("accelerometer"),
        gyroscope=cleaned.get("gyroscope"),
        magnetometer=cleaned.get("magnetometer"),
        source=source,
        accuracy_kind=accuracy_kind,
        problems=tuple(problems),
    )


def _as_radius68(gps: pd.DataFrame, accuracy_kind: str, source: str) -> pd.DataFrame:
    """The accuracy column as the radius holding 68 % (``[gps] accuracy_kind`` says what it was).

    Every later stage reads accuracies so: fusion's GPS weights, grouping gate and radii. A GPX
    track's accuracy is geosigns' own estimate from its HDOP (already a 68 % radius), so a kind there
    is a mistake, not a convention."""
    if accuracy_kind == "radius68" or "accuracy_m" not in gps:
        return gps
    if source == "gpx":
        raise TourFormatError(
            f"tour.toml: [gps] accuracy_kind = {accuracy_kind!r} does not apply to a GPX track (its "
            "accuracy is estimated from HDOP as a 68 % radius); remove the key"
        )
    return gps.assign(accuracy_m=gps["accuracy_m"] * ACCURACY_KINDS[accuracy_kind])


def _one_frame_size(frameset: FrameSet, images_dir: Path) -> tuple[FrameSet, list[str]]:
    """The frames of the tour's most common size (ties: the first frame's); the others are left out and
    reported. A box becomes a bearing and a distance through the angle of view per pixel, which holds for
    one image size (one camera) only."""
    size_of = {f: (i.width_px, i.height_px) for f, i in frameset.info.items()}
    sizes = [size_of[f] for f in frameset.frames["file"]]
    counts = Counter(sizes)
    if len(counts) <= 1:
        return frameset, []
    first = (frameset.camera_info.width_px, frameset.camera_info.height_px)
    keep = max(counts, key=lambda size: (counts[size], size == first))
    same = np.array([size == keep for size in sizes])
    other = frameset.frames.loc[~same, "file"].tolist()
    frames = frameset.frames.loc[same].reset_index(drop=True)
    camera_info = frameset.camera_info
    if keep != first:  # the camera's EXIF from a kept frame: read again with its tags (only the first
        # frame's were read when frames.csv gave the times)
        file = min(frames["file"])
        camera_info = read_jpeg(images_dir / file, with_exif=True)
    listed = ", ".join(other[:3]) + (", ..." if len(other) > 3 else "")
    problem = (
        f"left out {len(other)} frame(s) of another size than the tour's {keep[0]}x{keep[1]} ({listed}): "
        "one tour is one camera; put another camera's frames in a tour folder of their own"
    )
    kept_info = {f: i for f, i in frameset.info.items() if size_of[f] == keep}
    return FrameSet(frames, kept_info, camera_info, frameset.problems), [problem]


MIN_SENSOR_COVER = 0.5
"""A sensor series covering fewer of the frames' times than this share is reported (another clock?)."""


def _over_the_frames(
    series: pd.DataFrame | None, frame_times_s: np.ndarray, label: str
) -> tuple[pd.DataFrame | None, list[str]]:
    """The series, or None when none of it lies within the frames' times: a sensor logged on another
    clock (a zone, a phone's uptime) would otherwise drop out of the filter's cues without a word."""
    if series is None or not len(frame_times_s):
        return series, []
    t = series["time_s"].to_numpy(dtype=float)
    covered = float(np.mean((frame_times_s >= t.min()) & (frame_times_s <= t.max())))
    span = (
        f"{iso_utc(t.min())} to {iso_utc(t.max())}; the frames {iso_utc(frame_times_s.min())} to "
        + iso_utc(frame_times_s.max())
    )
    if covered == 0.0:
        return None, [f"{label}: left out, none of it lies within the frames' times ({span}): another clock?"]
    if covered < MIN_SENSOR_COVER:
        return series, [f"{label}: covers only {covered:.0%} of the frames' times ({span})"]
    return series, []


def _gps_source(
    tour_dir: Path,
) -> tuple[str, str, pd.DataFrame | None, dict[str, pd.DataFrame], list[str]]:
    """(source, file name, raw GPS or None for EXIF, raw sensor series, problems) of the tour folder."""
    sensors = read_sensor_csvs(tour_dir)
    if present(tour_dir / "gps.csv"):
        gps, problems = read_gps_csv(tour_dir / "gps.csv")
        return "canonical", "gps.csv", gps, sensors, problems
    top = sorted(p for p in tour_dir.iterdir() if present(p) and p.is_file())  # a link to nothing: an error
    rides = [
        p
        for p in top
        if p.suffix.lower() not in {".csv", ".toml", ".gpx", ".md", ".json"} and is_simra_file(p)
    ]
    if len(rides) > 1:
        raise TourFormatError(
            f"{tour_dir} holds {len(rides)} SimRa ride files "
            f"({', '.join(p.name for p in rides)}); keep one per tour"
        )
    if rides:
        ride = read_simra(rides[0])
        simra_sensors = {"accelerometer": ride.accelerometer}
        if ride.gyroscope is not None:
            simra_sensors["gyroscope"] = ride.gyroscope
        return "simra", rides[0].name, ride.gps, {**sensors, **simra_sensors}, list(ride.problems)
    tracks = [p for p in top if p.suffix.lower() == ".gpx"]
    if len(tracks) > 1:
        raise TourFormatError(f"{tour_dir} holds {len(tracks)} .gpx files; keep one per tour")
    if tracks:
        return "gpx", tracks[0].name, read_gpx(tracks[0]), sensors, []
    return "exif", "EXIF GPS", None, sensors, []


def _gps_from_exif(frameset: FrameSet) -> pd.DataFrame:
    """One GPS row per frame that carries EXIF GPSLatitude/GPSLongitude, at the frame's time."""
    frames = frameset.frames
    info = [frameset.info[f] for f in frames["file"]]
    gps = pd.DataFrame(
        {
            "time_s": frames["time_s"].to_numpy(),
            "lat": [i.lat for i in info],
            "lon": [i.lon for i in info],
            "speed_mps": [i.speed_mps for i in info],
            "bearing_deg": [i.bearing_deg for i in info],
            "accuracy_m": [i.accuracy_m for i in info],
        },
        dtype=float,
    )
    if gps[["lat", "lon"]].isna().all().any():
        raise TourFormatError(
            "no GPS source: add gps.csv (docs/tour-format.md), a SimRa ride file or a .gpx track, "
            "or use frames with EXIF GPS tags"
        )
    return gps


def load_tour_config(tour_dir: Path, base: Config | None = None) -> Config:
    """``base`` (default: the defaults) overlaid with the stage tables ([filter], [detect], ...) of the
    tour's tour.toml."""
    base = Config() if base is None else base
    return base.overlay(read_tour_toml(Path(tour_dir)), source=str(Path(tour_dir) / "tour.toml"))
