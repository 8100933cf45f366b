from pathlib import Path

import numpy as np
import pytest
from jpegs import plain_jpeg, write

from geosigns.errors import TourFormatError
from geosigns.ingest import load_tour

GPX = """<?xml version="1.0" encoding="UTF-8"?>
<gpx version="1.1" creator="test" xmlns="http://www.topografix.com/GPX/1/1">
<trk><trkseg>
{points}
</trkseg></trk></gpx>
"""


def gpx_tour(root: Path, points: str, n_frames: int = 8) -> Path:
    (root / "ride.gpx").write_text(GPX.format(points=points))
    rows = ["file,time"]
    for i in range(n_frames):
        write(root / "images" / f"f{i}.jpg", plain_jpeg())
        rows.append(f"f{i}.jpg,2024-05-01T10:00:{i + 1:02d}+02:00")
    (root / "frames.csv").write_text("\n".join(rows) + "\n")
    return root


def track_points(n: int = 10) -> str:
    return "\n".join(
        f'<trkpt lat="52.5" lon="{13.4 + i * 5 / 67_700:.7f}"><ele>35</ele>'
        f"<time>2024-05-01T08:00:{i:02d}Z</time><hdop>0.8</hdop></trkpt>"
        for i in range(n)
    )


def test_gpx_track_is_the_gps_source(tmp_path: Path) -> None:
    tour = load_tour(gpx_tour(tmp_path, track_points()))
    assert tour.source == "gpx" and len(tour.gps) == 10 and len(tour.frames) == 8
    np.testing.assert_allclose(tour.gps["accuracy_m"], 4.0)  # hdop 0.8 x 5 m
    np.testing.assert_allclose(tour.gps["altitude_m"], 35.0)
    np.testing.assert_allclose(tour.frames["heading_deg"], 90.0, atol=1.0)


def test_accuracy_kind_is_refused_for_a_gpx_track(tmp_path: Path) -> None:
    gpx_tour(tmp_path, track_points())
    (tmp_path / "tour.toml").write_text("[gps]\naccuracy_kind = 'sigma'\n")
    with pytest.raises(TourFormatError, match=r"does not apply to a GPX track .*; remove the key"):
        load_tour(tmp_path)


def test_gpx_without_points_is_fatal(tmp_path: Path) -> None:
    gpx_tour(tmp_path, "")
    with pytest.raises(TourFormatError, match="has no track or route points"):
        load_tour(tmp_path)


def test_gpx_points_without_time_are_fatal(tmp_path: Path) -> None:
    gpx_tour(tmp_path, '<trkpt lat="52.5" lon="13.4"></trkpt>')
    with pytest.raises(TourFormatError, match="no GPX point has a <time>"):
        load_tour(tmp_path)


def test_malformed_gpx_is_fatal(tmp_path: Path) -> None:
    gpx_tour(tmp_path, "<trkpt lat=")
    with pytest.raises(TourFormatError, match="not a readable GPX file"):
        load_tour(tmp_path)
