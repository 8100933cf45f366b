import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from tour_folders import write_tour

from geosigns.cli import cli


def test_inspect_reports_the_tour(tmp_path: Path) -> None:
    write_tour(tmp_path)
    result = CliRunner().invoke(cli, ["inspect", str(tmp_path), "--format", "json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["frames"] == 20 and summary["source"] == "canonical"
    assert summary["duration_s"] == 19.0
    assert summary["rates_hz"]["gps"] == 1.0 and summary["rates_hz"]["accelerometer"] == 10.0
    assert summary["gps_accuracy_m"]["p50"] == 4.0
    assert summary["camera"]["source"].startswith("default") and summary["problems"] == []
    text = CliRunner().invoke(cli, ["inspect", str(tmp_path)])
    assert text.exit_code == 0 and "frames:        20" in text.output


def _break_column(root: Path) -> None:
    gps = root / "gps.csv"
    gps.write_text(gps.read_text().replace("time,lat", "time,latitude"))


def _empty_images(root: Path) -> None:
    for image in (root / "images").iterdir():
        image.unlink()


def _folder_for_file(name: str):  # type: ignore[no-untyped-def]
    def damage(root: Path) -> None:
        (root / name).unlink(missing_ok=True)
        (root / name).mkdir()

    return damage


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda root: (root / "gps.csv").unlink(), "no GPS source"),
        (_break_column, "missing column 'lat'"),
        (_empty_images, "no frames"),
        (lambda root: (root / "gps.csv").write_text(""), "gps.csv is empty"),
        (_folder_for_file("gps.csv"), "gps.csv: Is a directory"),
        (_folder_for_file("tour.toml"), "tour.toml: Is a directory"),
        (_folder_for_file("gyroscope.csv"), "gyroscope.csv: Is a directory"),
    ],
)
def test_bad_tours_fail_with_one_line_and_exit_1(tmp_path: Path, damage, message: str) -> None:  # type: ignore[no-untyped-def]
    write_tour(tmp_path)
    damage(tmp_path)
    for command in ("inspect", "filter"):
        result = CliRunner().invoke(cli, [command, str(tmp_path)])
        assert result.exit_code == 1
        assert result.output.startswith("Error: ") and message in result.output
        assert result.output.count("\n") == 1 and "Traceback" not in result.output


def test_missing_tour_folder_is_a_usage_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope"
    result = CliRunner().invoke(cli, ["inspect", str(missing)])
    assert result.exit_code == 2
    assert f"Error: Invalid value for 'TOUR_DIR': Directory '{missing}' does not exist." in result.stderr


def test_a_bug_names_itself_in_one_line_and_shows_its_traceback_with_v(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import geosigns.ingest.summary as summary

    def broken(tour: object) -> None:
        raise ZeroDivisionError("a tour no test had")

    monkeypatch.setattr(summary, "summarize_tour", broken)
    write_tour(tmp_path)
    result = CliRunner().invoke(cli, ["inspect", str(tmp_path)])
    assert result.exit_code == 1 and result.output.count("\n") == 1 and "Traceback" not in result.output
    assert result.output.startswith("Error: internal error (ZeroDivisionError: a tour no test had)")
    assert "please report it" in result.output
    verbose = CliRunner().invoke(cli, ["-v", "inspect", str(tmp_path)])
    assert isinstance(verbose.exception, ZeroDivisionError)


def test_a_library_message_with_newlines_is_still_one_line(tmp_path: Path) -> None:
    """pandas' C parser ends its message with a newline: a SimRa ride with a row of extra fields had
    printed a second line holding only ')'."""
    ride = "72#1\nkey,lat\n=====\n72#1\nlat,lon,X,Y,Z,timeStamp,acc,a,b,c\n"
    ride += ",,1,2,3,1700000000000,,0,0,0\n,,1,2,3,1700000000100,,0,0,0,9,9\n"
    (tmp_path / "VM2_1").write_text(ride)
    result = CliRunner().invoke(cli, ["inspect", str(tmp_path)])
    assert result.exit_code == 1 and "unreadable SimRa ride CSV" in result.output
    assert "saw 12" in result.output and result.output.count("\n") == 1
