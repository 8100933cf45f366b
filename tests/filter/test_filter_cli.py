import json
from pathlib import Path

import cv2
import numpy as np
from click.testing import CliRunner

from geosigns.cli import cli

T0_S = 1_700_000_000.0


def write_braking_tour(root: Path) -> Path:
    """60 s of GPS at 1 Hz: 5 m/s, braking to 1 m/s between 30 s and 34 s; frames at 1 fps."""
    t = np.arange(61.0)
    speed = np.interp(t, [0, 30, 34, 60], [5, 5, 1, 1])
    east_m = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) / 2)])
    rows = ["time,lat,lon,speed_mps"] + [
        f"{T0_S + ti},52.5,{13.4 + e / 67_700:.8f},{v}" for ti, e, v in zip(t, east_m, speed, strict=True)
    ]
    (root / "gps.csv").write_text("\n".join(rows) + "\n")
    _, jpeg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    (root / "images").mkdir()
    frames = ["file,time"]
    for i in range(60):
        (root / "images" / f"{i:02d}.jpg").write_bytes(jpeg.tobytes())
        frames.append(f"{i:02d}.jpg,{T0_S + i + 0.5}")
    (root / "frames.csv").write_text("\n".join(frames) + "\n")
    return root


def test_filter_json_lists_kept_frames_with_reasons(tmp_path: Path) -> None:
    write_braking_tour(tmp_path)
    result = CliRunner().invoke(cli, ["filter", str(tmp_path), "--format", "json", "--frames", "motion"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["mode"] == "motion" and report["cues"] == "speed_drop"
    assert report["frames"] == 60 and 0 < report["kept"] < 15
    assert {f["file"] for f in report["kept_frames"]} >= {"31.jpg", "32.jpg"}
    assert all(f["reasons"] == ["speed_drop"] for f in report["kept_frames"])
    text = CliRunner().invoke(cli, ["filter", str(tmp_path), "--frames", "motion"])
    assert text.exit_code == 0
    assert text.stdout.startswith(f"motion (speed_drop), kept {report['kept']} of 60 frames")


def test_filter_dedup_option_thins_the_kept_frames(tmp_path: Path) -> None:
    write_braking_tour(tmp_path)
    motion = ["filter", str(tmp_path), "--format", "json", "--frames", "motion"]
    full = json.loads(CliRunner().invoke(cli, motion).stdout)
    result = CliRunner().invoke(cli, [*motion, "--min-distance-m", "6"])
    assert result.exit_code == 0
    assert 0 < json.loads(result.stdout)["kept"] < full["kept"]


def test_filter_settings_typo_in_tour_toml_exits_1(tmp_path: Path) -> None:
    write_braking_tour(tmp_path)
    (tmp_path / "tour.toml").write_text("[filter]\nbump_kk = 3\n")
    result = CliRunner().invoke(cli, ["filter", str(tmp_path)])
    assert result.exit_code == 1 and "bump_kk" in result.output and result.output.count("\n") == 1
