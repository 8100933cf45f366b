"""EXIF reading checked on real camera and phone JPEGs (../shared/data/exif), with the camera each implies.

python benchmarks/ingest/exif_samples.py      # writes exif_samples.md next to this script
"""

from __future__ import annotations

import sys
from pathlib import Path

import exifread
import pandas as pd

from geosigns.ingest.camera import resolve_camera
from geosigns.ingest.exif import read_jpeg
from geosigns.provenance import git_revision

HERE = Path(__file__).resolve().parent
SAMPLES = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "exif"


def gps_clock(path: Path) -> str:
    with path.open("rb") as fh:
        stamp = exifread.process_file(fh, details=False).get("GPS GPSTimeStamp")
    if stamp is None:
        return "-"
    h, m, sec = (float(v) for v in stamp.values)
    return f"{int(h):02d}:{int(m):02d}:{sec:05.2f}"


def main() -> int:
    files = sorted(SAMPLES.glob("*.jpg")) if SAMPLES.is_dir() else []
    if not files:
        print(f"skipped: no JPEGs in {SAMPLES.resolve()} (the shared data folder is absent)")
        return 0
    lines = [
        "# EXIF reading on real files",
        "",
        f"`python benchmarks/ingest/exif_samples.py` at git {git_revision()} on `../shared/data/exif/*.jpg`. "
        "Time is EXIF",
        "DateTimeOriginal + SubSecTimeOriginal + OffsetTimeOriginal (UTC when there is no offset).",
        "",
        "GPSTimeStamp (UTC) is shown to check the camera clock: where, in a tour, every frame without an",
        "offset differs from it by one whole quarter hour (within 2 min, at most 14 h), ingest reads the",
        "clock in that zone; a clock off by other amounts (set wrong) is read as UTC and needs",
        "`[time] camera_offset_s`. The time column here is read_jpeg's, before that.",
        "",
        "| file | model | size (px) | time (UTC) | offset tag | GPSTimeStamp | lat | lon | bearing (deg) "
        "| f (mm) | f35 (mm) | hfov (deg) | camera source |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for path in files:
        info = read_jpeg(path)
        camera = resolve_camera({}, info, (info.width_px, info.height_px))
        when = pd.Timestamp(info.time_s, unit="s", tz="UTC").isoformat() if info.time_s is not None else "-"
        lines.append(
            f"| {path.name} | {info.model or '-'} | {info.width_px}x{info.height_px} | {when} | "
            f"{'yes' if info.time_has_offset else 'no'} | {gps_clock(path)} | "
            f"{info.lat:.6f} | {info.lon:.6f} | "
            f"{info.bearing_deg if info.bearing_deg is not None else '-'} | {info.focal_length_mm or '-'} | "
            f"{info.focal_length_35mm or '-'} | {camera.hfov_deg:.1f} | {camera.source} |"
        )
    text = "\n".join(lines) + "\n"
    (HERE / "exif_samples.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
