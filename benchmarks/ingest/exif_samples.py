"""EXIF reading checked on real camera and phone JPEGs (../shared/data/exif), with the camera each implies,
and what reading a frame's header costs beside decoding it.

python benchmarks/ingest/exif_samples.py      # writes exif_samples.md next to this script

Ingest reads every frame's header: its size and EXIF orientation (all EXIF for the first frame and for
EXIF-only tours). exifread has no "IFD0 only", so a JPEG without an Orientation tag is read further; the
timing table puts that beside ``cv2.imread`` of the same file, which detection pays per kept frame anyway.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import exifread
import numpy as np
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


def median_ms(call: Callable[[Path], object], path: Path, repeats: int = 21) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        call(path)
        times.append(time.perf_counter() - started)
    return 1e3 * statistics.median(times)


def timing_lines(files: list[Path]) -> list[str]:
    """Header reads vs decoding, per file; plus a full-HD JPEG without EXIF (OpenCV writes none)."""
    rng = np.random.default_rng(0)
    noise = cv2.GaussianBlur((rng.random((1080, 1920, 3)) * 255).astype(np.uint8), (0, 0), 3)
    lines = [
        "",
        "## Cost of reading a frame's header",
        "",
        "Median of 21 reads each, this machine, same run: `read_jpeg` as ingest reads every frame (size + "
        "EXIF orientation) and as it reads the first frame (all EXIF), and `cv2.imread` (the decode "
        "detection does per kept frame).",
        "",
        "| file | bytes | size + orientation [ms] | all EXIF [ms] | cv2.imread [ms] | header / decode |",
        "|---|---|---|---|---|---|",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        plain = Path(tmp) / "full-hd-no-exif.jpg"
        cv2.imwrite(str(plain), noise, [cv2.IMWRITE_JPEG_QUALITY, 90])
        for path in [*files, plain]:
            header = median_ms(lambda p: read_jpeg(p, with_exif=False), path)
            full = median_ms(read_jpeg, path)
            decode = median_ms(lambda p: cv2.imread(str(p)), path)
            lines.append(
                f"| {path.name} | {path.stat().st_size:,} | {header:.2f} | {full:.2f} | {decode:.1f} | "
                f"{header / decode:.1%} |"
            )
    return lines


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
    lines += timing_lines(files)
    text = "\n".join(lines) + "\n"
    (HERE / "exif_samples.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
