import os
from pathlib import Path

import numpy as np
import pytest
from jpegs import plain_jpeg, write
from tour_folders import LAT0, T0_S, east_lon, write_gps, write_tour

from geosigns.config import FilterConfig
from geosigns.errors import TourFormatError
from geosigns.filter import filter_frames
from geosigns.ingest import load_tour, load_tour_config
from geosigns.ingest.frames import read_frames
from geosigns.ingest.summary import format_summary, summarize_tour
from geosigns.records import FRAME_COLUMNS


def test_canonical_tour_interpolates_every_frame(tmp_path: Path) -> None:
    tour = load_tour(write_tour(tmp_path, toml="[camera]\nhfov_deg = 70.0\n"))
    frames = tour.frames
    assert tour.source == "canonical" and tour.problems == ()
    assert tuple(frames.columns) == FRAME_COLUMNS and len(frames) == 20
    # frame i is at T0 + 0.5 + i: halfway between two fixes 5 m apart
    np.testing.assert_allclose(frames["lon"], east_lon(5.0 * (0.5 + np.arange(20))), rtol=0, atol=1e-8)
    np.testing.assert_allclose(frames["lat"], LAT0)
    np.testing.assert_allclose(frames["speed_mps"], 5.0, atol=0.01)
    np.testing.assert_allclose(frames["heading_deg"], 90.0, atol=0.01)
    np.testing.assert_allclose(frames["gps_accuracy_m"], 4.0)
    assert tour.camera.hfov_deg == 70.0 and tour.camera.source == "tour.toml hfov_deg"
    assert (tour.camera.image_width_px, tour.camera.image_height_px) == (32, 24)
    assert tour.accelerometer is not None and len(tour.accelerometer) == 220
    assert tour.gyroscope is None


def test_column_names_match_case_insensitively(tmp_path: Path) -> None:
    write_tour(tmp_path)
    gps = tmp_path / "gps.csv"
    gps.write_text(gps.read_text().replace("time,lat,lon,accuracy_m", "TIME, Lat ,LON,Accuracy_M"))
    assert len(load_tour(tmp_path).frames) == 20


def test_missing_or_misspelled_column_is_named(tmp_path: Path) -> None:
    write_tour(tmp_path)
    gps = tmp_path / "gps.csv"
    gps.write_text(gps.read_text().replace("time,lat,", "time,latt,"))
    with pytest.raises(TourFormatError, match=r"gps.csv: missing column 'lat' \(is 'latt' a misspelling\?\)"):
        load_tour(tmp_path)


def test_unreadable_csv_says_how_to_fix_it(tmp_path: Path) -> None:
    write_tour(tmp_path)
    gps = tmp_path / "gps.csv"
    original = gps.read_bytes()
    gps.write_bytes(original.replace(b"accuracy_m", b"accuracy_m,g\xe9nauigkeit", 1))  # Latin-1, not UTF-8
    with pytest.raises(TourFormatError, match=r"gps.csv is not a readable CSV file \(.*\); save it as UTF-8"):
        load_tour(tmp_path)
    gps.write_bytes(original + b"1,2,3,4,5,6,7\n")  # a row with more fields than the header
    with pytest.raises(
        TourFormatError, match=r"; every row needs as many comma-separated fields as the header"
    ):
        load_tour(tmp_path)


def test_frames_of_another_size_are_left_out_and_reported(tmp_path: Path) -> None:
    write_tour(tmp_path)
    for name in ("frame_000.jpg", "frame_007.jpg"):  # the first frame too: the tour keeps the common size
        write(tmp_path / "images" / name, plain_jpeg(64, 48))
    tour = load_tour(tmp_path)
    assert len(tour.frames) == 18 and "frame_000.jpg" not in set(tour.frames["file"])
    assert (tour.camera.image_width_px, tour.camera.image_height_px) == (32, 24)
    assert any(
        p.startswith(
            "left out 2 frame(s) of another size than the tour's 32x24 (frame_000.jpg, frame_007.jpg)"
        )
        and "a tour folder of their own" in p
        for p in tour.problems
    )
    # two frames of two sizes: the first frame's wins the tie
    write_tour(tmp_path / "two", n_frames=2)
    write(tmp_path / "two" / "images" / "frame_001.jpg", plain_jpeg(64, 48))
    two = load_tour(tmp_path / "two")
    assert two.frames["file"].tolist() == ["frame_000.jpg"] and two.camera.image_width_px == 32


def test_iso_times_with_offsets_are_read(tmp_path: Path) -> None:
    write_tour(tmp_path)
    frames_csv = tmp_path / "frames.csv"
    # the first frame written as local time in +01:00: the same instant as T0 + 0.5
    lines = frames_csv.read_text().splitlines()
    lines[1] = "frame_000.jpg,2023-11-14T23:13:20.5+01:00"
    frames_csv.write_text("\n".join(lines) + "\n")
    assert load_tour(tmp_path).frames["time_s"].iat[0] == pytest.approx(T0_S + 0.5)


def test_bad_lat_lon_rows_are_dropped_and_reported(tmp_path: Path) -> None:
    write_tour(tmp_path)
    gps = tmp_path / "gps.csv"
    lines = gps.read_text().splitlines()
    lines[3] = lines[3].replace(f"{LAT0:.8f}", "north")
    lines[4] = lines[4].replace(f"{LAT0:.8f}", "NaN")
    lines[5] = lines[5].replace(f"{LAT0:.8f}", "95.0")
    gps.write_text("\n".join(lines) + "\n")
    tour = load_tour(tmp_path)
    assert len(tour.gps) == 19
    assert any(
        "dropped 3 GPS rows with missing, non-numeric or out-of-range lat/lon" in p for p in tour.problems
    )
    np.testing.assert_allclose(tour.frames["lat"], LAT0)


def test_all_bad_positions_are_fatal(tmp_path: Path) -> None:
    write_tour(tmp_path)
    write_gps(tmp_path, T0_S + np.arange(5.0), np.full(5, 91.0), np.full(5, 13.0))
    with pytest.raises(TourFormatError, match="none of its 5 GPS rows"):
        load_tour(tmp_path)


def test_unsorted_and_repeated_timestamps_are_repaired_and_reported(tmp_path: Path) -> None:
    write_tour(tmp_path)
    gps = tmp_path / "gps.csv"
    header, *rows = gps.read_text().splitlines()
    rows[2], rows[3] = rows[3], rows[2]
    rows.insert(5, rows[5])
    gps.write_text("\n".join([header, *rows]) + "\n")
    tour = load_tour(tmp_path)
    assert np.all(np.diff(tour.gps["time_s"]) > 0) and len(tour.gps) == 22
    assert any("not in time order; sorted" in p for p in tour.problems)
    assert any("dropped 1 GPS rows with a repeated timestamp" in p for p in tour.problems)


@pytest.mark.parametrize("stray", ["2000-01-01T00:00:00Z", "0", "-5", "1e300", "inf"])
def test_a_fix_logged_before_the_clock_was_set_is_dropped_not_resampled(tmp_path: Path, stray: str) -> None:
    # one such row used to stretch the filter's 10 Hz grid over decades (a 62 GiB array)
    write_tour(tmp_path)
    gps = tmp_path / "gps.csv"
    header, *rows = gps.read_text().splitlines()
    rows[0] = stray + rows[0][rows[0].index(",") :]
    gps.write_text("\n".join([header, *rows]) + "\n")
    accel = tmp_path / "accelerometer.csv"
    header, *rows = accel.read_text().splitlines()
    accel.write_text("\n".join([header, "0,0.1,0.2,9.81", *rows]) + "\n")
    tour = load_tour(tmp_path)
    assert len(tour.gps) == 21 and tour.gps["time_s"].min() == T0_S + 1
    assert tour.accelerometer is not None and tour.accelerometer["time_s"].min() == T0_S
    stray_lines = [p for p in tour.problems if "more than 12 h from the others' times" in p]
    unreadable = [p for p in tour.problems if "GPS rows without a readable time" in p]
    assert len(stray_lines) + len(unreadable) == 2 and any("accelerometer.csv" in p for p in stray_lines)
    assert filter_frames(tour, FilterConfig())["keep"].any()


def test_the_days_of_a_multi_day_ride_are_kept_and_a_misdated_half_is_fatal(tmp_path: Path) -> None:
    write_tour(tmp_path)
    gps = tmp_path / "gps.csv"
    header, *rows = gps.read_text().splitlines()

    def moved(by_s: float, count: int) -> list[str]:
        return [f"{T0_S + by_s + k:.3f}" + row[row.index(",") :] for k, row in enumerate((rows * 2)[:count])]

    gps.write_text("\n".join([header, *rows, *moved(86400.0, 30)]) + "\n")  # the next day: no stray
    tour = load_tour(tmp_path)
    assert len(tour.gps) == 52 and not any("12 h" in p for p in tour.problems)
    gps.write_text("\n".join([header, *rows, *moved(400 * 86400.0, 30)]) + "\n")
    with pytest.raises(TourFormatError, match="GPS times span 400 days; a tour is one recording"):
        load_tour(tmp_path)


def test_an_image_size_in_tour_toml_other_than_the_frames_is_reported(tmp_path: Path) -> None:
    write_tour(tmp_path, toml="[camera]\nimage_width_px = 64\n")
    tour = load_tour(tmp_path)
    assert tour.camera.image_width_px == 64  # as asked: the override is for headers not to be trusted
    assert any("tour.toml [camera] gives 64×" in p and "the frames are 32×" in p for p in tour.problems)
    write_tour(tmp_path, toml="[camera]\nimage_width_px = 32\n")
    assert not any("[camera] gives" in p for p in load_tour(tmp_path).problems)


def test_frames_with_repeated_time_are_dropped(tmp_path: Path) -> None:
    write_tour(tmp_path)
    frames_csv = tmp_path / "frames.csv"
    frames_csv.write_text(frames_csv.read_text().replace(f"{T0_S + 1.5:.3f}", f"{T0_S + 0.5:.3f}"))
    tour = load_tour(tmp_path)
    assert len(tour.frames) == 19
    assert any("dropped 1 frame(s) with a repeated time: frame_001.jpg" in p for p in tour.problems)


def test_frames_outside_the_gps_range_are_dropped(tmp_path: Path) -> None:
    write_tour(tmp_path, n_frames=20)
    write_gps(tmp_path, T0_S + np.arange(11.0), np.full(11, LAT0), east_lon(5.0 * np.arange(11.0)))
    tour = load_tour(tmp_path)
    assert len(tour.frames) == 10  # frames at T0+0.5 ... T0+9.5
    assert any("dropped 10 frame(s) outside the GPS time range" in p for p in tour.problems)


def test_no_frame_inside_the_gps_range_points_at_the_offset(tmp_path: Path) -> None:
    write_tour(tmp_path, toml="[time]\ncamera_offset_s = 3600\n")
    with pytest.raises(TourFormatError, match="camera_offset_s"):
        load_tour(tmp_path)


def test_camera_and_mount_offsets_are_applied(tmp_path: Path) -> None:
    write_tour(tmp_path, toml="[time]\ncamera_offset_s = 0.25\n[mount]\nheading_offset_deg = 280\n")
    frames = load_tour(tmp_path).frames
    assert frames["time_s"].iat[0] == pytest.approx(T0_S + 0.25)
    np.testing.assert_allclose(frames["heading_deg"], 10.0, atol=0.01)  # (90 + 280) mod 360


def test_corrupt_and_truncated_jpegs_are_skipped_and_reported(tmp_path: Path) -> None:
    write_tour(tmp_path)
    images = tmp_path / "images"
    whole = (images / "frame_003.jpg").read_bytes()
    (images / "frame_003.jpg").write_bytes(whole[: len(whole) // 2])
    (images / "frame_007.jpg").write_bytes(b"this is not a jpeg at all")
    (images / "frame_009.jpg").write_bytes(b"")
    tour = load_tour(tmp_path)
    assert len(tour.frames) == 17
    assert not {"frame_003.jpg", "frame_007.jpg", "frame_009.jpg"} & set(tour.frames["file"])
    line = next(p for p in tour.problems if "unreadable JPEG" in p)
    assert line.startswith("skipped 3 unreadable JPEG(s): frame_003.jpg: truncated JPEG")


def test_frames_csv_rows_for_missing_files_are_reported(tmp_path: Path) -> None:
    write_tour(tmp_path)
    (tmp_path / "images" / "frame_004.jpg").unlink()
    tour = load_tour(tmp_path)
    assert len(tour.frames) == 19
    assert any("1 listed file(s) not in images/: frame_004.jpg" in p for p in tour.problems)


def test_empty_images_folder_is_fatal(tmp_path: Path) -> None:
    write_tour(tmp_path)
    for image in (tmp_path / "images").iterdir():
        image.unlink()
    with pytest.raises(TourFormatError, match=r"no frames: .*images holds no \.jpg files; see docs"):
        load_tour(tmp_path)


def test_the_images_folder_given_as_the_tour_says_to_pass_the_tour(tmp_path: Path) -> None:
    tour = write_tour(tmp_path / "tour")
    with pytest.raises(
        TourFormatError, match="looks like a tour's images folder: pass the tour folder above"
    ):
        load_tour(tour / "images")


def test_no_gps_source_is_fatal(tmp_path: Path) -> None:
    write_tour(tmp_path)
    (tmp_path / "gps.csv").unlink()
    with pytest.raises(TourFormatError, match=r"no GPS source: add gps\.csv"):
        load_tour(tmp_path)


def test_sensor_csv_problems_are_reported_not_fatal(tmp_path: Path) -> None:
    write_tour(tmp_path)
    (tmp_path / "gyroscope.csv").write_text("time,x,y,z\n1700000000,a,b,c\n")
    tour = load_tour(tmp_path)
    assert tour.gyroscope is None
    assert any("gyroscope.csv: no usable rows" in p for p in tour.problems)
    accel = tmp_path / "accelerometer.csv"
    header, *rows = accel.read_text().splitlines()
    accel.write_text("\n".join([header, f"{T0_S + 0.05:.3f},1e300,0,9.81", *rows]) + "\n")
    tour = load_tour(tmp_path)
    assert tour.accelerometer is not None and len(tour.accelerometer) == len(rows)
    assert any("accelerometer.csv: dropped 1 rows" in p and "impossible" in p for p in tour.problems)


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ("[camera\nhfov_deg = 1", "not valid TOML"),
        ("[camara]\nhfov_deg = 60\n", r"unknown table\(s\) camara"),
        ("[camera]\nhfov = 60\n", r"unknown key\(s\) hfov in \[camera\]"),
        ("[camera]\nhfov_deg = -5\n", "hfov_deg must be a positive finite number"),
        (
            "[camera]\nfocal_length_mm = inf\nsensor_width_mm = 5.6\n",
            "focal_length_mm must be a positive finite",
        ),
        (
            "[camera]\nfocal_length_mm = 4\nsensor_width_mm = inf\n",
            "sensor_width_mm must be a positive finite",
        ),
        ("[camera]\nfocal_length_mm = 4\n", "needs both focal_length_mm and sensor_width_mm"),
        ("[camera]\nimage_width_px = 960.5\n", "image_width_px must be a whole number of pixels"),
        ('[time]\ncamera_offset_s = "1h"\n', "camera_offset_s must be a finite number"),
        ("[time]\ncamera_offset_s = inf\n", "camera_offset_s must be a finite number, got inf"),
        ("[mount]\nheading_offset = 3\n", r"\[mount\] may only hold heading_offset_deg"),
        ("[gps]\naccuracy = 'cep'\n", r"\[gps\] may only hold accuracy_kind"),
        ("[gps]\naccuracy_kind = 'CEP50'\n", r"accuracy_kind = 'CEP50': expected one of 'radius68', 'sigma'"),
    ],
)
def test_bad_tour_toml_is_a_clear_error(tmp_path: Path, toml: str, message: str) -> None:
    write_tour(tmp_path, toml=toml)
    with pytest.raises(TourFormatError, match=message):
        load_tour(tmp_path)


@pytest.mark.parametrize(("kind", "factor"), [("sigma", 1.5096), ("cep", 1.2822), ("drms", 1.0674)])
def test_accuracy_kind_gives_the_68_percent_radius(tmp_path: Path, kind: str, factor: float) -> None:
    tour = load_tour(write_tour(tmp_path, toml=f"[gps]\naccuracy_kind = '{kind}'\n"))
    assert tour.accuracy_kind == kind
    np.testing.assert_allclose(tour.gps["accuracy_m"], 4.0 * factor, rtol=1e-4)
    np.testing.assert_allclose(tour.frames["gps_accuracy_m"], 4.0 * factor, rtol=1e-4)
    summary = summarize_tour(tour)
    assert summary["gps_accuracy_m"]["read_as"] == kind
    assert f"68 % radius from the source's {kind}" in format_summary(summary)


def test_tour_toml_stage_tables_overlay_the_config(tmp_path: Path) -> None:
    write_tour(tmp_path, toml="[filter]\nbump_k = 3.5\n")
    assert load_tour_config(tmp_path).filter.bump_k == 3.5


def test_frames_without_exif_time_and_no_frames_csv(tmp_path: Path) -> None:
    write_tour(tmp_path, frames_csv=False)
    with pytest.raises(TourFormatError, match=r"no frame has an EXIF DateTimeOriginal; add frames.csv"):
        load_tour(tmp_path)


def test_frames_in_subfolders_keep_their_relative_path(tmp_path: Path) -> None:
    write_tour(tmp_path, n_frames=3)
    write(tmp_path / "images" / "cam2" / "a.jpg", (tmp_path / "images" / "frame_000.jpg").read_bytes())
    frames_csv = tmp_path / "frames.csv"
    frames_csv.write_text(frames_csv.read_text() + f"cam2/a.jpg,{T0_S + 3.25}\n")
    assert load_tour(tmp_path).frames["file"].iat[-1] == "cam2/a.jpg"


def test_frames_behind_a_linked_images_folder_are_read_and_fingerprinted(tmp_path: Path) -> None:
    """A tour's images/ kept on other storage: ingest reads them, and the stage fingerprints (the same
    listing) notice an edited frame; hidden files (macOS ``._`` copies) are neither read nor hashed."""
    from geosigns.dataset import TourDataset

    tour = write_tour(tmp_path / "tour")
    (tour / "images").rename(tmp_path / "storage")
    (tour / "images").symlink_to(tmp_path / "storage", target_is_directory=True)
    (tmp_path / "storage" / "._frame_000.jpg").write_bytes(b"AppleDouble, not a JPEG")
    (tmp_path / "storage" / "loop").symlink_to(tmp_path / "storage", target_is_directory=True)
    loaded = load_tour(tour)
    assert len(loaded.frames) == 20 and loaded.problems == ()
    dataset = TourDataset(tour, tmp_path / "out")
    before = dataset.input_files()
    assert sum(name.startswith("images/frame_") for name, _, _ in before) == 20
    write(tmp_path / "storage" / "frame_003.jpg", plain_jpeg(40, 30))
    assert dataset.input_files() != before
    # a link to a frame that is gone: that frame reported unreadable, not the tour failing
    (tmp_path / "storage" / "frame_004.jpg").unlink()
    (tmp_path / "storage" / "frame_004.jpg").symlink_to(tmp_path / "gone.jpg")
    loaded = load_tour(tour)
    assert len(loaded.frames) == 18 and any("frame_004.jpg" in p for p in loaded.problems)  # 003: resized


def test_an_accuracy_of_zero_is_unknown_not_a_perfect_fix(tmp_path: Path) -> None:
    """Loggers write 0 for an unknown accuracy: kept, it made every sighting's GPS sigma 0 and the
    fusion's fit divided by it (an internal error)."""
    tour = write_tour(tmp_path)
    lines = (tour / "gps.csv").read_text().splitlines()
    values = ["0.0", "-3", "inf"]
    lines[1:4] = [line.rsplit(",", 1)[0] + "," + v for line, v in zip(lines[1:4], values, strict=True)]
    (tour / "gps.csv").write_text("\n".join(lines) + "\n")
    loaded = load_tour(tour)
    assert loaded.gps["accuracy_m"].isna().sum() == 3 and (loaded.gps["accuracy_m"].dropna() == 4.0).all()
    assert any("3 GPS fixes report an accuracy of 0, below 0 or infinite" in p for p in loaded.problems)


def test_two_columns_that_differ_only_in_case_are_named(tmp_path: Path) -> None:
    tour = write_tour(tmp_path)
    lines = (tour / "gps.csv").read_text().splitlines()
    lines[0] = lines[0].replace("accuracy_m", "LAT")  # had been an internal error (a frame, not a column)
    (tour / "gps.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(TourFormatError, match=r"gps\.csv: columns 'lat' and 'LAT' are one column"):
        load_tour(tour)


@pytest.mark.parametrize("kind", ['["sigma"]', "{ a = 1 }", "3"])
def test_an_accuracy_kind_that_is_no_text_is_named(tmp_path: Path, kind: str) -> None:
    tour = write_tour(tmp_path, toml=f"[gps]\naccuracy_kind = {kind}\n")
    with pytest.raises(TourFormatError, match=r"\[gps\] accuracy_kind = .*: expected one of 'radius68'"):
        load_tour(tour)


def test_the_camera_comes_from_a_kept_frame_when_the_first_is_of_another_size(tmp_path: Path) -> None:
    """frames.csv gives the times, so only the first frame's EXIF is read; when that frame is left out
    for its size, the camera had fallen back to the default angle of view without a word."""
    from jpegs import exif_jpeg

    tour = write_tour(tmp_path)
    for i in range(20):
        write(tour / "images" / f"frame_{i:03d}.jpg", exif_jpeg(focal_length_35mm=30, orientation=1))
    write(tour / "images" / "frame_000.jpg", plain_jpeg(64, 48))
    camera = load_tour(tour).camera
    assert camera.source == "EXIF FocalLengthIn35mmFilm"
    assert camera.hfov_deg == pytest.approx(np.degrees(2 * np.arctan(36 / 60)))


def test_a_frame_whose_name_is_not_utf8_is_skipped_and_said(tmp_path: Path) -> None:
    """Bytes of another encoding in a file name had been an internal error (pandas' text takes none)."""
    write_tour(tmp_path)
    latin = tmp_path / "images" / os.fsdecode(b"fr\xe9me.jpg")
    (tmp_path / "images" / "frame_003.jpg").rename(latin)
    frames = read_frames(tmp_path, 0.0, need_exif=False)
    assert "frame_003.jpg" not in set(frames.frames["file"]) and latin.name not in set(frames.frames["file"])
    assert any("whose file name is not UTF-8 (rename them): fr\\xe9me.jpg" in p for p in frames.problems)


@pytest.mark.parametrize("name", ["tour.toml", "accelerometer.csv", "frames.csv", "gps.csv"])
def test_a_link_to_nothing_is_an_error_not_an_absent_file(tmp_path: Path, name: str) -> None:
    """A tour.toml or sensor linked from storage no longer mounted had been read as absent: the default
    camera, or the bump cue gone, without a word."""
    write_tour(tmp_path)
    (tmp_path / name).unlink(missing_ok=True)
    (tmp_path / name).symlink_to(tmp_path / "gone" / name)
    with pytest.raises(
        TourFormatError, match=rf"{name} is a link to nothing \(.*gone/{name}\); fix the link"
    ):
        load_tour(tmp_path)


def test_a_fifo_where_a_file_goes_is_an_error_not_a_hang(tmp_path: Path) -> None:
    write_tour(tmp_path)
    (tmp_path / "gps.csv").unlink()
    os.mkfifo(tmp_path / "gps.csv")
    with pytest.raises(TourFormatError, match=r"gps\.csv is no regular file"):
        load_tour(tmp_path)


def test_a_sensor_on_another_clock_is_left_out_and_said(tmp_path: Path) -> None:
    """An accelerometer logged two hours off (its zone) had been kept, matched no frame, and the filter
    still said its bump cue ran."""
    write_tour(tmp_path)
    accel = tmp_path / "accelerometer.csv"
    header, *rows = accel.read_text().splitlines()
    shifted = [f"{float(r.split(',')[0]) + 7200:.3f},{r.split(',', 1)[1]}" for r in rows]
    accel.write_text("\n".join([header, *shifted]) + "\n")
    tour = load_tour(tmp_path)
    assert tour.accelerometer is None
    assert any(
        "accelerometer.csv: left out, none of it lies within the frames' times" in p for p in tour.problems
    )
    accel.write_text("\n".join([header, *rows[: len(rows) // 4]]) + "\n")  # a quarter: kept, and said
    tour = load_tour(tmp_path)
    assert tour.accelerometer is not None
    assert any("accelerometer.csv: covers only 2" in p for p in tour.problems)


def test_optional_gps_values_that_are_no_numbers_are_unknown_and_said(tmp_path: Path) -> None:
    write_tour(tmp_path)
    gps = tmp_path / "gps.csv"
    header, *rows = gps.read_text().splitlines()
    column = header.split(",").index("accuracy_m")
    edited = [",".join("n/a" if k == column else v for k, v in enumerate(r.split(","))) for r in rows[:3]]
    gps.write_text("\n".join([header, *edited, *rows[3:]]) + "\n")
    tour = load_tour(tmp_path)
    assert tour.gps["accuracy_m"].isna().sum() == 3
    assert any(
        "gps.csv: 3 accuracy_m value(s) are no numbers (e.g. 'n/a'): read as unknown" in p
        for p in tour.problems
    )
