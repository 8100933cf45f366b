"""What one JPEG tells about itself: pixel size (from the frame header), EXIF time, GPS and lens.

Only the header segments are parsed and the end-of-image marker is looked up from the end of a memory
map, so a frame costs a few page reads, not a decode. A file that is not a JPEG, has no frame header, or
is cut off before its end-of-image marker raises TourFormatError; the caller skips and reports it.
"""

from __future__ import annotations

import logging
import mmap
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import exifread

from geosigns.errors import TourFormatError

log = logging.getLogger(__name__)

# EXIF gives GPS DOP, not metres; accuracy ≈ DOP x a typical user range error of 5 m (documented).
DOP_TO_ACCURACY_M = 5.0
_SPEED_TO_MPS = {"K": 1000 / 3600, "M": 1609.344 / 3600, "N": 1852 / 3600}
# SOFn markers carry the frame size; C4 (DHT), C8 (JPG) and CC (DAC) share the range but do not.
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_SOS, _EOI = 0xDA, 0xD9


@dataclass(frozen=True)
class JpegInfo:
    width_px: int
    height_px: int
    time_s: float | None = None  # camera clock, epoch seconds; None without DateTimeOriginal
    time_has_offset: bool = False  # False: DateTimeOriginal read as UTC (no OffsetTimeOriginal)
    gps_time_s: float | None = None  # GPSDateStamp + GPSTimeStamp: UTC, whole seconds at best
    lat: float | None = None
    lon: float | None = None
    bearing_deg: float | None = None  # GPSImgDirection, else GPSTrack
    accuracy_m: float | None = None
    speed_mps: float | None = None
    focal_length_mm: float | None = None
    focal_length_35mm: float | None = None
    model: str | None = None


def read_jpeg(path: Path, with_exif: bool = True) -> JpegInfo:
    """Size (and EXIF when asked) of one JPEG; TourFormatError when it is unreadable or truncated."""
    if path.exists() and not path.is_file():  # a FIFO would block the read
        raise TourFormatError(f"{path.name}: not a JPEG (no regular file)")
    try:
        with path.open("rb") as fh:
            if path.stat().st_size < 4:
                raise TourFormatError(f"{path.name}: not a JPEG (file too short)")
            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                width, height = _frame_size(buf, path.name)
            tags = _exif_tags(fh, path.name) if with_exif else _exif_tags(fh, path.name, "Orientation")
    except OSError as exc:
        raise TourFormatError(f"{path.name}: cannot read ({exc.strerror})") from exc
    if _number_of(tags, "Image Orientation") in ROTATED_ORIENTATIONS:
        width, height = height, width
    return JpegInfo(width_px=width, height_px=height, **_from_tags(tags))


ROTATED_ORIENTATIONS = (5, 6, 7, 8)
"""EXIF orientations of a frame stored a quarter turn off: OpenCV decodes it upright (as detection and
training see it), so its size is the header's with width and height swapped."""


def _number_of(tags: dict[str, Any], key: str) -> int | None:
    values = getattr(tags.get(key), "values", None)
    try:
        return int(values[0]) if values else None
    except (TypeError, ValueError):
        return None


def _frame_size(buf: mmap.mmap, name: str) -> tuple[int, int]:
    if buf[:2] != b"\xff\xd8":
        raise TourFormatError(f"{name}: not a JPEG (no start-of-image marker)")
    pos, size = 2, None
    while pos + 4 <= len(buf):
        if buf[pos] != 0xFF:
            raise TourFormatError(f"{name}: corrupt JPEG header at byte {pos}")
        marker = buf[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        length = int.from_bytes(buf[pos + 2 : pos + 4], "big")
        if marker in _SOF_MARKERS and pos + 9 <= len(buf):
            size = (
                int.from_bytes(buf[pos + 7 : pos + 9], "big"),
                int.from_bytes(buf[pos + 5 : pos + 7], "big"),
            )
        if marker == _SOS:
            break
        pos += 2 + length
    else:
        raise TourFormatError(f"{name}: truncated JPEG (ends inside its header)")
    if size is None or min(size) == 0:
        raise TourFormatError(f"{name}: corrupt JPEG (no frame size before the image data)")
    if buf.rfind(b"\xff\xd9", pos) < 0:
        raise TourFormatError(f"{name}: truncated JPEG (no end-of-image marker)")
    return size


def _exif_tags(fh: Any, name: str, stop_tag: str | None = None) -> dict[str, Any]:
    """Every tag, or those up to ``stop_tag`` (quietly: the frames read only for their size)."""
    fh.seek(0)
    try:
        if stop_tag is not None:
            return dict(exifread.process_file(fh, stop_tag=stop_tag, details=False, extract_thumbnail=False))
        return dict(exifread.process_file(fh, details=False))
    except Exception as exc:  # exifread raises assorted errors on damaged EXIF: lose the tags, keep the image
        if stop_tag is None:
            log.warning("%s: unreadable EXIF (%s); using the image without it", name, exc)
        return {}


def _from_tags(tags: dict[str, Any]) -> dict[str, Any]:
    def value(key: str) -> Any:
        tag = tags.get(key)
        return None if tag is None else tag.values

    def number(key: str) -> float | None:
        v = value(key)
        if isinstance(v, list) and v:
            v = v[0]
        try:
            return float(v) if v is not None else None
        except (TypeError, ValueError, ZeroDivisionError):
            return None

    time_s, has_offset = _exif_time(
        value("EXIF DateTimeOriginal"), value("EXIF SubSecTimeOriginal"), value("EXIF OffsetTimeOriginal")
    )
    gps_time_s = _gps_time(value("GPS GPSDate"), value("GPS GPSTimeStamp"))
    lat = _dms(value("GPS GPSLatitude"), value("GPS GPSLatitudeRef"), "S")
    lon = _dms(value("GPS GPSLongitude"), value("GPS GPSLongitudeRef"), "W")
    bearing = number("GPS GPSImgDirection")
    bearing = number("GPS GPSTrack") if bearing is None else bearing
    accuracy = number("GPS GPSHPositioningError") or number("GPS Tag 0x001F")
    if accuracy is None and (dop := number("GPS GPSDOP")) is not None:
        accuracy = dop * DOP_TO_ACCURACY_M
    speed = number("GPS GPSSpeed")
    if speed is not None:
        speed *= _SPEED_TO_MPS.get(str(value("GPS GPSSpeedRef") or "K").strip().upper(), _SPEED_TO_MPS["K"])
    model = str(value("Image Model") or "").strip()
    return {
        "time_s": time_s,
        "time_has_offset": has_offset,
        "gps_time_s": gps_time_s,
        "lat": lat,
        "lon": lon,
        "bearing_deg": bearing,
        "accuracy_m": accuracy,
        "speed_mps": speed,
        "focal_length_mm": number("EXIF FocalLength") or None,
        "focal_length_35mm": number("EXIF FocalLengthIn35mmFilm") or None,
        "model": model or None,
    }


def _exif_time(original: Any, subsec: Any, offset: Any) -> tuple[float | None, bool]:
    """DateTimeOriginal + SubSecTimeOriginal + OffsetTimeOriginal as epoch seconds (UTC when no offset)."""
    try:
        stamp = datetime.strptime(str(original).strip(), "%Y:%m:%d %H:%M:%S")
    except ValueError:  # absent, blank or "0000:00:00 00:00:00"
        return None, False
    zone = UTC
    has_offset = False
    text = str(offset or "").strip()
    if len(text) == 6 and text[0] in "+-" and text[3] == ":" and text[1:3].isdigit() and text[4:6].isdigit():
        hours, minutes = int(text[1:3]), int(text[4:6])
        if hours <= 14 and minutes < 60:  # the zones there are (−12:00 to +14:00); else damaged: ignored
            delta = timedelta(hours=hours, minutes=minutes)
            zone, has_offset = timezone(delta if text[0] == "+" else -delta), True
    digits = "".join(ch for ch in str(subsec or "") if ch.isdigit())
    fraction = float(f"0.{digits}") if digits else 0.0
    return stamp.replace(tzinfo=zone).timestamp() + fraction, has_offset


def _gps_time(date: Any, hms: Any) -> float | None:
    """GPSDateStamp ("2024:05:01") + GPSTimeStamp ([h, m, s] rationals) as UTC epoch seconds."""
    if not isinstance(hms, list) or len(hms) != 3:
        return None
    try:
        day = datetime.strptime(str(date).strip(), "%Y:%m:%d").replace(tzinfo=UTC)
        seconds = float(hms[0]) * 3600 + float(hms[1]) * 60 + float(hms[2])
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return day.timestamp() + seconds if 0 <= seconds < 86400 else None


def _dms(parts: Any, ref: Any, negative: str) -> float | None:
    if not isinstance(parts, list) or len(parts) != 3:
        return None
    try:
        degrees = float(parts[0]) + float(parts[1]) / 60 + float(parts[2]) / 3600
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return -degrees if str(ref or "").strip().upper() == negative else degrees
