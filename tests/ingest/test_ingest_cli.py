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


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda root: (root / "gps.csv").unlink(), "no GPS source"),
        (_break_column, "missing column 'lat'"),
        (_empty_images, "no frames"),
        (lambda root: (root / "gps.csv").write_text(""), "gps.csv is empty"),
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
    result = CliRunner().invoke(cli, ["inspect", str(tmp_path / "nope")])
    assert result.exit_code == 2
