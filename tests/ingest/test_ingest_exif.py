import math
from pathlib import Path

import numpy as np
import pytest
from jpegs import exif_jpeg, write
from tour_folders import write_tour

from geosigns.errors import TourFormatError
from geosigns.ingest import load_tour
from geosigns.ingest.camera import DEFAULT_HFOV_DEG, resolve_camera
from geosigns.ingest.exif import JpegInfo, read_jpeg

T_S = 1_714_550_400.0  # 2024-05-01T08:00:00Z


def test_exif_time_subseconds_offset_gps_and_lens(tmp_path: Path) -> None:
    path = write(
        tmp_path / "a.jpg",
        exif_jpeg(
            original="2024:05:01 10:00:00",
            subsec="25",
            offset="+02:00",
            lat=-33.5,
            lon=-70.25,
            img_direction_deg=123.5,
            dop=1.5,
            focal_length_mm=4.2,
            focal_length_35mm=26,
            model="Phone X",
            width_px=40,
            height_px=30,
        ),
    )
    info = read_jpeg(path)
    assert (info.width_px, info.height_px) == (40, 30)
    assert info.time_s == pytest.approx(T_S + 0.25) and info.time_has_offset
    assert info.lat == pytest.approx(-33.5, abs=1e-6) and info.lon == pytest.approx(-70.25, abs=1e-6)
    assert info.bearing_deg == pytest.approx(123.5)
    assert info.accuracy_m == pytest.approx(7.5)
    assert (info.focal_length_mm, info.focal_length_35mm, info.model) == (4.2, 26.0, "Phone X")


@pytest.mark.parametrize("offset", ["+25:00", "-24:00", "+99:99", "+00:99", "+0a:00"])
def test_a_damaged_exif_offset_is_ignored(tmp_path: Path, offset: str) -> None:
    """An offset no zone has: 24 h or more had been an internal error (every tour, as the first frame's EXIF
    is read), +00:99 had been read as +01:39. Ignored, as damaged EXIF is: the clock reads as UTC."""
    path = write(tmp_path / "a.jpg", exif_jpeg(original="2024:05:01 08:00:00", offset=offset))
    info = read_jpeg(path)
    assert info.time_s == pytest.approx(T_S) and not info.time_has_offset


def test_exif_only_tour_takes_gps_and_time_from_the_frames(tmp_path: Path) -> None:
    for i in range(6):
        write(
            tmp_path / "images" / f"{i}.jpg",
            exif_jpeg(original=f"2024:05:01 10:00:{2 * i:02d}", lat=52.5, lon=13.4 + i * 10 / 67_700),
        )
    write(tmp_path / "images" / "nogps.jpg", exif_jpeg(original="2024:05:01 10:00:05"))
    tour = load_tour(tmp_path)
    frames = tour.frames.set_index("file")
    assert tour.source == "exif" and len(frames) == 7
    np.testing.assert_allclose(frames["time_s"].drop("nogps.jpg"), T_S + 2 * np.arange(6))
    np.testing.assert_allclose(frames["speed_mps"], 5.0, rtol=0.02)
    np.testing.assert_allclose(frames["heading_deg"], 90.0, atol=1.0)
    # the frame without GPS tags is placed on the track by its time, between 2.jpg and 3.jpg
    assert frames.at["nogps.jpg", "lon"] == pytest.approx(13.4 + 25 / 67_700, abs=1e-7)
    assert any("EXIF GPS: dropped 1 GPS rows with missing" in p for p in tour.problems)


def test_frames_without_exif_time_are_skipped_and_naive_times_reported(tmp_path: Path) -> None:
    for i in range(3):
        write(
            tmp_path / "images" / f"{i}.jpg",
            exif_jpeg(original=f"2024:05:01 08:00:0{i}", offset=None, lat=52.5, lon=13.4 + i * 1e-4),
        )
    write(tmp_path / "images" / "untimed.jpg", exif_jpeg(original=None, lat=52.5, lon=13.4))
    tour = load_tour(tmp_path)
    assert list(tour.frames["file"]) == ["0.jpg", "1.jpg", "2.jpg"]
    assert tour.frames["time_s"].iat[0] == pytest.approx(T_S)  # read as UTC
    assert any("skipped 1 frame(s) without EXIF DateTimeOriginal" in p for p in tour.problems)
    assert any("no EXIF OffsetTimeOriginal" in p for p in tour.problems)


def test_images_without_any_gps_are_fatal(tmp_path: Path) -> None:
    write(tmp_path / "images" / "a.jpg", exif_jpeg())
    with pytest.raises(TourFormatError, match="no GPS source"):
        load_tour(tmp_path)


def test_camera_fallback_order() -> None:
    size = (4000, 3000)
    info = JpegInfo(4000, 3000, focal_length_mm=24.0, focal_length_35mm=112.0, model="COOLPIX P6000")
    from_toml = resolve_camera({"focal_length_mm": 4.0, "sensor_width_mm": 6.0}, info, size)
    assert from_toml.hfov_deg == pytest.approx(math.degrees(2 * math.atan(6 / 8)))
    assert from_toml.source.startswith("tour.toml")
    f35 = resolve_camera({}, info, size)
    assert f35.hfov_deg == pytest.approx(math.degrees(2 * math.atan(36 / 224)))
    assert f35.source == "EXIF FocalLengthIn35mmFilm"
    table = resolve_camera({}, JpegInfo(1, 1, focal_length_mm=24.0, model="COOLPIX P6000"), size)
    assert table.hfov_deg == pytest.approx(math.degrees(2 * math.atan(7.44 / 48)))
    assert table.source == "EXIF FocalLength + sensor width of COOLPIX P6000"
    default = resolve_camera({}, JpegInfo(1, 1, focal_length_mm=2.75, model="Unknown"), size)
    assert default.hfov_deg == pytest.approx(DEFAULT_HFOV_DEG) and default.source.startswith("default")
    assert (default.image_width_px, default.image_height_px) == size
    sized = resolve_camera({"image_width_px": 1920, "image_height_px": 1080}, None, size)
    assert (sized.image_width_px, sized.image_height_px) == (1920, 1080)


def test_tour_camera_comes_from_the_first_frames_exif(tmp_path: Path) -> None:
    for i in range(3):
        write(
            tmp_path / "images" / f"{i}.jpg",
            exif_jpeg(original=f"2024:05:01 10:00:0{i}", lat=52.5, lon=13.4 + i * 1e-4, focal_length_35mm=18),
        )
    camera = load_tour(tmp_path).camera
    assert camera.hfov_deg == pytest.approx(90.0) and camera.source == "EXIF FocalLengthIn35mmFilm"


def test_camera_exif_is_read_even_when_frames_csv_gives_the_times(tmp_path: Path) -> None:
    write_tour(tmp_path, n_frames=4)
    write(tmp_path / "images" / "frame_000.jpg", exif_jpeg(original=None, focal_length_35mm=36))
    camera = load_tour(tmp_path).camera
    assert camera.source == "EXIF FocalLengthIn35mmFilm"
    assert camera.hfov_deg == pytest.approx(math.degrees(2 * math.atan(0.5)))


@pytest.mark.parametrize(
    ("orientation", "size"), [(None, (32, 24)), (1, (32, 24)), (3, (32, 24)), (6, (24, 32))]
)
def test_a_frame_stored_a_quarter_turn_off_has_its_upright_size(
    tmp_path: Path, orientation: int | None, size: tuple[int, int]
) -> None:
    """OpenCV decodes a frame upright (EXIF orientation 6: turned a quarter): the header's 32×24 is then
    24 wide, as detection sees it; boxes had been placed in a frame of the header's width."""
    import cv2

    path = write(tmp_path / "f.jpg", exif_jpeg(orientation=orientation))
    for with_exif in (True, False):
        info = read_jpeg(path, with_exif=with_exif)
        assert (info.width_px, info.height_px) == size
    decoded = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert (decoded.shape[1], decoded.shape[0]) == size


def test_a_portrait_frame_sees_across_the_short_side() -> None:
    info = JpegInfo(1080, 1920, focal_length_35mm=26.0)
    portrait = resolve_camera({}, info, (1080, 1920))
    assert portrait.hfov_deg == pytest.approx(math.degrees(2 * math.atan(36 * 1080 / 1920 / 52)))
    landscape = resolve_camera({}, JpegInfo(1920, 1080, focal_length_35mm=26.0), (1920, 1080))
    assert landscape.hfov_deg == pytest.approx(math.degrees(2 * math.atan(36 / 52)))
    default = resolve_camera({}, None, (1080, 1920))
    assert default.hfov_deg == pytest.approx(math.degrees(2 * math.atan(36 * 1080 / 1920 / 52)))


def test_a_clock_without_offset_is_read_in_the_zone_its_gps_time_stamps_say(tmp_path: Path) -> None:
    """A camera on local time writes no OffsetTimeOriginal; its EXIF GPS time stamps (UTC) give the
    zone, a whole quarter hour off. A clock set wrong (a day and some minutes off) is read as UTC."""
    gps_utc = {
        "a": lambda i: f"2024:05:01 08:00:{2 * i + (i == 2):02d}",  # one fix a second older
        "b": lambda i: f"2024:04:30 09:47:{2 * i:02d}",
    }
    for folder, stamp in gps_utc.items():
        for i in range(4):
            write(
                tmp_path / folder / "images" / f"{i}.jpg",
                exif_jpeg(
                    original=f"2024:05:01 10:00:{2 * i:02d}",
                    offset=None,
                    lat=52.5,
                    lon=13.4 + i * 10 / 67_700,
                    gps_utc=stamp(i),
                ),
            )
    zoned = load_tour(tmp_path / "a")
    np.testing.assert_allclose(zoned.frames["time_s"], T_S + 2 * np.arange(4))
    assert any("their clock ran at UTC+02:00 by their EXIF GPS time stamps" in p for p in zoned.problems)
    wrong = load_tour(tmp_path / "b")
    np.testing.assert_allclose(wrong.frames["time_s"], T_S + 7200 + 2 * np.arange(4))
    assert any("read DateTimeOriginal as UTC" in p for p in wrong.problems)
