"""The frames of a tour: which JPEGs, when they were taken, and where the rider was at that moment."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
import pandas as pd

from geosigns.dataset import folder_files, printable_name
from geosigns.errors import TourFormatError
from geosigns.geometry import iso_utc
from geosigns.ingest.exif import JpegInfo, read_jpeg
from geosigns.ingest.heading import HOLD_BELOW_SPEED_MPS
from geosigns.ingest.tables import present, read_csv_table
from geosigns.ingest.timeparse import parse_times
from geosigns.ingest.track import interpolate_frames
from geosigns.progress import progress
from geosigns.records import FRAME_COLUMNS

JPEG_SUFFIXES = {".jpg", ".jpeg"}
MAX_NAMED = 3  # files named in one problem line


@dataclass(frozen=True)
class FrameSet:
    """Readable frames sorted by time (file, time_s on the GPS clock) and their JPEG facts by file.

    ``camera_info``: the first readable frame (by file name), whose EXIF describes the camera.
    """

    frames: pd.DataFrame
    info: dict[str, JpegInfo]
    camera_info: JpegInfo
    problems: tuple[str, ...]


def read_frames(tour_dir: Path, camera_offset_s: float, need_exif: bool) -> FrameSet:
    """Frames from images/ with times from frames.csv, else from EXIF; unusable frames are reported.

    ``camera_offset_s`` (camera clock minus GPS clock) is subtracted from every frame time.
    """
    images = tour_dir / "images"
    files = sorted(
        name
        for name, _, _ in (folder_files(images) if images.is_dir() else ())
        if PurePosixPath(name).suffix.lower() in JPEG_SUFFIXES
    )  # the listing the stage fingerprints are made of: hidden files (macOS ._ copies) left out
    problems: list[str] = []
    not_text = [printable_name(f) for f in files if printable_name(f) != f]
    if not_text:  # bytes of another encoding: no CSV, GeoJSON or terminal takes them
        problems.append(
            _listing(f"skipped {len(not_text)} frame(s) whose file name is not UTF-8 (rename them)", not_text)
        )
        files = [f for f in files if printable_name(f) == f]
    if not files:
        hint = (
            f"; {tour_dir} looks like a tour's images folder: pass the tour folder above it"
            if tour_dir.name == "images"
            and any(p.suffix.lower() in JPEG_SUFFIXES for p in tour_dir.iterdir())
            else "; see docs/tour-format.md"
        )
        raise TourFormatError(f"no frames: {images} holds no .jpg files{hint}")
    listed = tour_dir / "frames.csv"
    times: dict[str, float] = {}
    if present(listed):
        times = _times_from_csv(listed, set(files), problems)
        files = [f for f in files if f in times]
    info: dict[str, JpegInfo] = {}
    unreadable: list[str] = []
    for file in progress(files, desc="reading frames", unit="frame"):
        try:
            info[file] = read_jpeg(images / file, with_exif=need_exif or not times or not info)
        except TourFormatError as exc:
            unreadable.append(str(exc))
    if unreadable:
        problems.append(_listing(f"skipped {len(unreadable)} unreadable JPEG(s)", unreadable))
    if not times:
        times = _times_from_exif(info, problems)
    usable = [f for f in info if f in times]
    if not usable:
        raise TourFormatError(f"no usable frames in {images}: every frame is unreadable or has no time")
    frames = pd.DataFrame({"file": usable, "time_s": [times[f] - camera_offset_s for f in usable]})
    frames = frames.sort_values("time_s", kind="stable", ignore_index=True)
    repeated = frames["time_s"].duplicated()
    if repeated.any():
        problems.append(
            _listing(f"dropped {int(repeated.sum())} frame(s) with a repeated time", frames.file[repeated])
        )
        frames = frames[~repeated].reset_index(drop=True)
    return FrameSet(frames, info, next(iter(info.values())), tuple(problems))


def _times_from_csv(path: Path, files: set[str], problems: list[str]) -> dict[str, float]:
    table = read_csv_table(path, ("file", "time"))
    table["time_s"] = parse_times(table["time"], f"{path.name} column 'time'")
    no_time = table["time_s"].isna()
    if no_time.any():
        problems.append(
            _listing(f"frames.csv: dropped {int(no_time.sum())} row(s) without a time", table.file[no_time])
        )
    table = table[~no_time]
    absent = ~table["file"].isin(files)
    if absent.any():
        problems.append(
            _listing(f"frames.csv: {int(absent.sum())} listed file(s) not in images/", table.file[absent])
        )
    repeated = table["file"].duplicated()
    if repeated.any():
        problems.append(
            _listing(f"frames.csv: ignored {int(repeated.sum())} repeated file row(s)", table.file[repeated])
        )
    table = table[~absent & ~repeated]
    unlisted = len(files) - len(table)
    if unlisted:
        problems.append(f"frames.csv: ignored {unlisted} image(s) in images/ that it does not list")
    if table.empty:
        raise TourFormatError(f"{path}: no row names an image in images/ with a readable time")
    return dict(zip(table["file"], table["time_s"], strict=True))


def _times_from_exif(info: dict[str, JpegInfo], problems: list[str]) -> dict[str, float]:
    times = {f: i.time_s for f, i in info.items() if i.time_s is not None}
    untimed = [f for f in info if f not in times]
    if untimed:
        problems.append(
            _listing(
                f"skipped {len(untimed)} frame(s) without EXIF DateTimeOriginal (and no frames.csv)", untimed
            )
        )
    naive = [f for f in times if not info[f].time_has_offset]
    zone_s = _clock_zone_s([info[f] for f in naive])
    if naive and zone_s is not None:
        times.update({f: times[f] - zone_s for f in naive})
        problems.append(
            f"{len(naive)} frame(s) have no EXIF OffsetTimeOriginal: their clock ran at UTC"
            f"{_zone_text(zone_s)} by their EXIF GPS time stamps, and is read so"
        )
    elif naive:
        problems.append(
            f"{len(naive)} frame(s) have no EXIF OffsetTimeOriginal: read DateTimeOriginal as UTC; "
            "set [time] camera_offset_s in tour.toml if the camera clock was local time"
        )
    if info and not times:
        raise TourFormatError(
            "no frame has an EXIF DateTimeOriginal; add frames.csv (file,time) to give the frame times"
        )
    return times


ZONE_STEP_S = 900.0
"""Time zones are whole quarter hours off UTC."""
ZONE_SLACK_S = 120.0
"""How far a camera clock may be off its zone for the zone to be read from the GPS time stamps (a GPS
fix a little older than the photo, a clock a minute off)."""


def _clock_zone_s(frames: list[JpegInfo]) -> float | None:
    """The camera clock's zone (local minus UTC, s) where every frame's EXIF GPS time stamp says the
    same whole quarter hour within ZONE_SLACK_S, at most 14 h; None otherwise (a clock set wrong: read
    as UTC, as before)."""
    deltas = [f.time_s - f.gps_time_s for f in frames if f.time_s is not None and f.gps_time_s is not None]
    if not frames or len(deltas) < len(frames):
        return None
    zones = np.round(np.asarray(deltas) / ZONE_STEP_S) * ZONE_STEP_S
    if len(set(zones)) != 1 or abs(zones[0]) > 14 * 3600:
        return None
    if np.abs(np.asarray(deltas) - zones[0]).max() > ZONE_SLACK_S:
        return None
    return float(zones[0])


def _zone_text(zone_s: float) -> str:
    minutes = round(abs(zone_s) / 60)
    return f"{'+' if zone_s >= 0 else '-'}{minutes // 60:02d}:{minutes % 60:02d}"


def place_frames(
    frames: pd.DataFrame, gps: pd.DataFrame, heading_offset_deg: float
) -> tuple[pd.DataFrame, list[str]]:
    """FRAME_COLUMNS for the frames inside the GPS time range; the others are dropped and reported."""
    t0, t1 = float(gps["time_s"].iat[0]), float(gps["time_s"].iat[-1])
    inside = frames["time_s"].between(t0, t1)
    problems = []
    if not inside.any():
        raise TourFormatError(
            f"no frame lies inside the GPS time range ({_utc(t0)} to {_utc(t1)}; frames "
            f"{_utc(frames.time_s.iat[0])} to {_utc(frames.time_s.iat[-1])}); "
            "check the frame times or [time] camera_offset_s in tour.toml"
        )
    if not inside.all():
        problems.append(
            _listing(
                f"dropped {int((~inside).sum())} frame(s) outside the GPS time range", frames.file[~inside]
            )
        )
    frames = frames[inside].reset_index(drop=True)
    placed = interpolate_frames(gps, frames["time_s"].to_numpy())
    placed["heading_deg"] = (placed["heading_deg"] + heading_offset_deg) % 360.0
    if placed["heading_deg"].isna().all():
        problems.append(
            f"the rider never moved at {HOLD_BELOW_SPEED_MPS} m/s or more: frame headings are unknown (NaN)"
        )
    return pd.concat([frames, placed], axis=1)[list(FRAME_COLUMNS)], problems


def _listing(head: str, names: pd.Series | list[str]) -> str:
    names = list(names)
    shown = ", ".join(str(n) for n in names[:MAX_NAMED])
    return f"{head}: {shown}{', ...' if len(names) > MAX_NAMED else ''}"


def _utc(time_s: float) -> str:
    return iso_utc(time_s)
