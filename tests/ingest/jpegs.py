"""Tiny JPEGs with hand-built EXIF (DateTimeOriginal, GPS, focal length) for the ingest tests."""

from __future__ import annotations

import struct
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

ASCII, SHORT, LONG, RATIONAL = 2, 3, 4, 5
Entry = tuple[int, int, object]  # tag, type, value (str, int, or list of numbers for RATIONAL)


def plain_jpeg(width_px: int = 32, height_px: int = 24) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.full((height_px, width_px, 3), 100, np.uint8))
    assert ok
    return buf.tobytes()


def _value_bytes(kind: int, value: object) -> tuple[int, bytes]:
    if kind == ASCII:
        raw = str(value).encode() + b"\0"
        return len(raw), raw
    if kind in (SHORT, LONG):
        return 1, struct.pack("<H" if kind == SHORT else "<I", int(value))  # type: ignore[call-overload]
    numbers = value if isinstance(value, list) else [value]
    raw = b""
    for number in numbers:
        fraction = Fraction(number).limit_denominator(1_000_000)
        raw += struct.pack("<II", fraction.numerator, fraction.denominator)
    return len(numbers), raw


def _ifd(entries: list[Entry], start: int) -> bytes:
    entries = sorted(entries)
    data_start = start + 2 + 12 * len(entries) + 4
    head, data = struct.pack("<H", len(entries)), b""
    for tag, kind, value in entries:
        count, raw = _value_bytes(kind, value)
        if len(raw) <= 4:
            head += struct.pack("<HHI", tag, kind, count) + raw.ljust(4, b"\0")
        else:
            head += struct.pack("<HHII", tag, kind, count, data_start + len(data))
            data += raw + b"\0" * (len(raw) % 2)
    return head + struct.pack("<I", 0) + data


def _dms(degrees: float) -> list[float]:
    d = int(abs(degrees))
    m = int((abs(degrees) - d) * 60)
    return [d, m, round((abs(degrees) - d - m / 60) * 3600, 4)]


def exif_jpeg(
    *,
    original: str | None = "2024:05:01 10:00:00",
    subsec: str | None = None,
    offset: str | None = "+02:00",
    lat: float | None = None,
    lon: float | None = None,
    img_direction_deg: float | None = None,
    dop: float | None = None,
    focal_length_mm: float | None = None,
    focal_length_35mm: int | None = None,
    model: str | None = None,
    orientation: int | None = None,
    gps_utc: str | None = None,
    width_px: int = 32,
    height_px: int = 24,
) -> bytes:
    """A JPEG whose APP1 segment carries exactly the tags given."""
    exif: list[Entry] = []
    if original is not None:
        exif.append((0x9003, ASCII, original))
    if subsec is not None:
        exif.append((0x9291, ASCII, subsec))
    if offset is not None:
        exif.append((0x9011, ASCII, offset))
    if focal_length_mm is not None:
        exif.append((0x920A, RATIONAL, focal_length_mm))
    if focal_length_35mm is not None:
        exif.append((0xA405, SHORT, focal_length_35mm))
    gps: list[Entry] = []
    if lat is not None and lon is not None:
        gps += [
            (0x0001, ASCII, "N" if lat >= 0 else "S"),
            (0x0002, RATIONAL, _dms(lat)),
            (0x0003, ASCII, "E" if lon >= 0 else "W"),
            (0x0004, RATIONAL, _dms(lon)),
        ]
    if img_direction_deg is not None:
        gps += [(0x0010, ASCII, "T"), (0x0011, RATIONAL, img_direction_deg)]
    if dop is not None:
        gps.append((0x000B, RATIONAL, dop))
    if gps_utc is not None:  # "2024:05:01 08:00:00"
        day, clock = gps_utc.split()
        gps += [(0x0007, RATIONAL, [float(v) for v in clock.split(":")]), (0x001D, ASCII, day)]
    ifd0: list[Entry] = [(0x0110, ASCII, model)] if model else []
    if orientation is not None:
        ifd0.append((0x0112, SHORT, orientation))
    pointers = [(0x8769, LONG, 0)] * bool(exif) + [(0x8825, LONG, 0)] * bool(gps)
    size0 = len(_ifd(ifd0 + pointers, 8))
    exif_at = 8 + size0
    exif_ifd = _ifd(exif, exif_at) if exif else b""
    gps_at = exif_at + len(exif_ifd)
    resolved = [(tag, LONG, exif_at if tag == 0x8769 else gps_at) for tag, _, _ in pointers]
    tiff = b"II*\0" + struct.pack("<I", 8) + _ifd(ifd0 + resolved, 8) + exif_ifd
    tiff += _ifd(gps, gps_at) if gps else b""
    app1 = b"Exif\0\0" + tiff
    image = plain_jpeg(width_px, height_px)
    return image[:2] + b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1 + image[2:]


def write(path: Path, data: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path
