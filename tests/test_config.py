"""Stage configs are validated on load: one line naming the source, table, key, value and what is allowed."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import click
import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from geosigns.cli import cli
from geosigns.config import (
    PROJECTIONS,
    Config,
    ConfigError,
    DetectConfig,
    FilterConfig,
    LocalizeConfig,
    option_type,
    rules,
)
from geosigns.errors import GeosignsError

SOURCE = "/rides/a/tour.toml"
TABLES = {"filter": FilterConfig, "detect": DetectConfig, "localize": LocalizeConfig}
DOCS = Path(__file__).resolve().parents[1] / "docs" / "tour-format.md"


def overlay(table: str, key: str, value: Any) -> Config:
    return Config().overlay({table: {key: value}}, source=SOURCE)


def test_defaults_are_valid_and_an_empty_overlay_changes_nothing() -> None:
    assert Config().overlay({}, source=SOURCE) == Config()
    other_tables = {"camera": {"hfov_deg": 60}, "time": {"camera_offset_s": 1.0}}
    assert Config().overlay({"filter": {}, "detect": {}, "localize": {}, **other_tables}) == Config()


@pytest.mark.parametrize(
    ("table", "key", "value"),
    [
        ("filter", "speed_drop_threshold_mps2", 0.0),
        ("filter", "bump_k", 3),  # an integer where a number goes
        ("filter", "bump_k", 1e-9),
        ("filter", "dedup_min_distance_m", 0.0),
        ("filter", "dedup_min_turn_deg", 0),
        ("filter", "dedup_min_turn_deg", 180.0),
        ("filter", "mode", "all"),
        ("filter", "target_reduction", 1),
        ("filter", "min_frames_every_s", 0.5),
        ("filter", "keep_all_max_frames", 0),
        ("detect", "n_scales", 1),
        ("detect", "scale_factor", 1.0001),
        ("detect", "t_min", 0.01),
        ("detect", "t_min", 1.0),
        ("detect", "nms_iou", 1.0),
        ("detect", "class_nms_iou", 1),
        ("detect", "gate", False),
        ("localize", "projection", "paper"),
        ("localize", "gps_filter", True),
        ("localize", "max_distance_m", math.inf),
        ("localize", "max_stray_size", 0),
        ("localize", "max_distance_ratio", 1.0),
        ("localize", "max_facing_diff_deg", 180.0),
        ("localize", "plate_merge_radius_m", 0.0),
    ],
)
def test_values_at_the_range_edges_load(table: str, key: str, value: Any) -> None:
    assert getattr(getattr(overlay(table, key, value), table), key) == value


@pytest.mark.parametrize(
    ("table", "key", "value", "expected"),
    [
        # [filter]: wrong type, out of range
        ("filter", "bump_k", "high", "bump_k = 'high': expected a finite number > 0"),
        ("filter", "bump_k", True, "bump_k = true: expected a finite number > 0"),  # bool is no number here
        ("filter", "speed_sigma_s", 0.0, "speed_sigma_s = 0.0: expected a finite number in [0.1, 600]"),
        (
            "filter",
            "speed_drop_threshold_mps2",
            -1,
            "speed_drop_threshold_mps2 = -1: expected a finite number >= 0",
        ),
        (
            "filter",
            "dedup_min_turn_deg",
            181,
            "dedup_min_turn_deg = 181: expected a finite number in [0, 180]",
        ),
        (
            "filter",
            "bump_long_sigma_s",
            math.nan,
            "bump_long_sigma_s = nan: expected a finite number in [0.1, 600]",
        ),
        ("filter", "mode", "some", "mode = 'some': expected one of 'adaptive', 'motion', 'all'"),
        # inf only where it means "no limit"; a Gaussian of 1e12 s would need a kernel no memory holds
        ("filter", "bump_k", math.inf, "bump_k = inf: expected a finite number > 0"),
        (
            "filter",
            "bump_long_sigma_s",
            1e12,
            "bump_long_sigma_s = 1000000000000.0: expected a finite number in [0.1, 600]",
        ),
        ("localize", "robust_scale", math.inf, "robust_scale = inf: expected a finite number >= 0.1"),
        ("localize", "shared_error_m", math.inf, "shared_error_m = inf: expected a finite number >= 0"),
        ("detect", "first_scale", 1e6, "first_scale = 1000000.0: expected a finite number in (0, 4]"),
        ("filter", "target_reduction", 0.5, "target_reduction = 0.5: expected a finite number >= 1"),
        ("filter", "min_frames_every_m", 0, "min_frames_every_m = 0: expected a number > 0"),
        ("filter", "keep_all_max_frames", 2.0, "keep_all_max_frames = 2.0: expected an integer >= 0"),
        # [detect]
        ("detect", "n_scales", 2.0, "n_scales = 2.0: expected an integer in [1, 32]"),
        ("detect", "n_scales", 0, "n_scales = 0: expected an integer in [1, 32]"),
        # inside the old ranges, yet a ZeroDivisionError, an OverflowError and a fit of NaN
        ("filter", "speed_sigma_s", 1e-300, "speed_sigma_s = 1e-300: expected a finite number in [0.1, 600]"),
        ("detect", "n_scales", 100000, "n_scales = 100000: expected an integer in [1, 32]"),
        ("localize", "robust_scale", 1e-300, "robust_scale = 1e-300: expected a finite number >= 0.1"),
        ("detect", "scale_factor", 1, "scale_factor = 1: expected a finite number > 1"),
        ("detect", "first_scale", -1.0, "first_scale = -1.0: expected a finite number in (0, 4]"),
        ("detect", "t_min", 1.5, "t_min = 1.5: expected a finite number in (0, 1]"),
        ("detect", "nms_iou", 0, "nms_iou = 0: expected a finite number in (0, 1]"),
        ("detect", "class_nms_iou", "0.3", "class_nms_iou = '0.3': expected a finite number in (0, 1]"),
        ("detect", "gate", "no", "gate = 'no': expected true or false"),
        ("detect", "gate", 0, "gate = 0: expected true or false"),
        # [localize]: wrong type, out of range, wrong choice
        ("localize", "projection", "fisheye", "projection = 'fisheye': expected one of 'pinhole', 'paper'"),
        ("localize", "projection", 1, "projection = 1: expected one of 'pinhole', 'paper'"),
        ("localize", "gps_filter", 1, "gps_filter = 1: expected true or false"),
        ("localize", "max_stray_size", 2.5, "max_stray_size = 2.5: expected an integer >= 0"),
        ("localize", "max_stray_size", -1, "max_stray_size = -1: expected an integer >= 0"),
        ("localize", "max_distance_ratio", 0.5, "max_distance_ratio = 0.5: expected a finite number >= 1"),
        (
            "localize",
            "max_facing_diff_deg",
            270,
            "max_facing_diff_deg = 270: expected a finite number in [0, 180]",
        ),
        ("localize", "bearing_sigma_deg", [3.0], "bearing_sigma_deg = [3.0]: expected a finite number > 0"),
    ],
)
def test_a_wrong_value_is_one_line_naming_source_table_key_value_and_what_is_allowed(
    table: str, key: str, value: Any, expected: str
) -> None:
    with pytest.raises(ConfigError) as caught:
        overlay(table, key, value)
    assert str(caught.value) == f"{SOURCE} [{table}] {expected}"


def test_every_field_of_every_table_is_checked() -> None:
    for table, cls in TABLES.items():
        assert set(rules(cls)) == {f.name for f in dataclasses.fields(cls)}
        for key in rules(cls):
            bad = ["a list"] if rules(cls)[key].kind is str else "x"
            line = rf"^{re.escape(SOURCE)} \[{table}\] {key} = .*: expected [^\n]+$"
            with pytest.raises(ConfigError, match=line):
                overlay(table, key, bad)


def test_configs_made_in_code_are_checked_too() -> None:
    with pytest.raises(ConfigError, match=r"^\[filter\] bump_k = -1: expected a finite number > 0$"):
        FilterConfig(bump_k=-1)
    with pytest.raises(ConfigError, match=r"^\[detect\] t_min = 2.0: expected a finite number in \(0, 1\]$"):
        dataclasses.replace(DetectConfig(), t_min=2.0)
    assert issubclass(ConfigError, GeosignsError)  # the CLI's one-line error, exit 1
    assert LocalizeConfig(max_stray_size=np.int64(3), max_distance_m=np.float64(50)).max_stray_size == 3


def test_optional_fields_take_none_and_required_ones_do_not() -> None:
    unset = DetectConfig(n_scales=None, scale_factor=None, first_scale=None, class_nms_iou=None)
    assert unset.n_scales is None
    with pytest.raises(ConfigError, match=r"\[detect\] t_min = None: expected a finite number in \(0, 1\]"):
        DetectConfig(t_min=None)  # type: ignore[arg-type]


def test_unknown_keys_and_non_tables_are_config_errors() -> None:
    with pytest.raises(ConfigError, match=r"unknown key\(s\) t_mni in \[detect\]"):
        overlay("detect", "t_mni", 0.3)
    with pytest.raises(ConfigError, match=r"\[localize\] must be a table"):
        Config().overlay({"localize": 3}, source=SOURCE)


def test_projection_choices_are_the_projectors() -> None:
    from geosigns.localize.project import PROJECTIONS as PROJECTORS

    assert PROJECTIONS == PROJECTORS


def _cli_type(command: str, option: str) -> click.ParamType:
    params = cli.commands[command].params  # type: ignore[attr-defined]
    return next(p.type for p in params if option in p.opts)


@pytest.mark.parametrize(
    ("command", "option", "cls", "key"),
    [
        ("filter", "--min-distance-m", FilterConfig, "dedup_min_distance_m"),
        ("filter", "--min-turn-deg", FilterConfig, "dedup_min_turn_deg"),
        ("detect", "--t-min", DetectConfig, "t_min"),
    ],
)
def test_cli_options_have_the_config_ranges(command: str, option: str, cls: type, key: str) -> None:
    given, wanted = _cli_type(command, option), option_type(cls, key)
    assert type(given) is type(wanted) and given.to_info_dict() == wanted.to_info_dict()


def write_tour(root: Path, toml: str) -> Path:
    """A tiny canonical tour: 10 s of GPS at 1 Hz going east at 5 m/s, an accelerometer, 8 frames."""
    root.mkdir()
    gps = ["time,lat,lon,speed_mps"] + [f"{1.7e9 + t},52.5,{13.4 + 5 * t / 67_700:.8f},5" for t in range(11)]
    (root / "gps.csv").write_text("\n".join(gps) + "\n")
    acc = ["time,x,y,z"] + [f"{1.7e9 + t / 10:.1f},0.1,0.2,9.81" for t in range(101)]
    (root / "accelerometer.csv").write_text("\n".join(acc) + "\n")
    _, jpeg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    (root / "images").mkdir()
    for i in range(8):
        (root / "images" / f"{i}.jpg").write_bytes(jpeg.tobytes())
    frames = "".join(f"{i}.jpg,{1.7e9 + i + 0.5}\n" for i in range(8))
    (root / "frames.csv").write_text("file,time\n" + frames)
    (root / "tour.toml").write_text(toml)
    return root


def test_cli_filter_with_a_bad_tour_toml_value_is_one_line_exit_1(tmp_path: Path) -> None:
    good = write_tour(tmp_path / "good", "[filter]\nbump_k = 3\n")
    assert CliRunner().invoke(cli, ["filter", str(good)]).exit_code == 0
    tour = write_tour(tmp_path / "bad", '[filter]\nbump_k = "high"\n')
    result = CliRunner().invoke(cli, ["filter", str(tour)])
    assert result.exit_code == 1
    assert (
        result.stderr
        == f"Error: {tour / 'tour.toml'} [filter] bump_k = 'high': expected a finite number > 0\n"
    )
    assert "Traceback" not in result.output


def test_cli_option_out_of_range_is_a_usage_error(tmp_path: Path) -> None:
    tour = write_tour(tmp_path / "tour", "")
    result = CliRunner().invoke(cli, ["filter", str(tour), "--min-turn-deg", "200"])
    assert result.exit_code == 2 and "'--min-turn-deg': 200.0 is not in the range 0<=x<=180" in result.stderr
    image = tour / "images" / "0.jpg"
    result = CliRunner().invoke(cli, ["detect", str(image), "--t-min", "1.5"])
    assert result.exit_code == 2 and "'--t-min': 1.5 is not in the range 0<x<=1" in result.stderr
    result = CliRunner().invoke(cli, ["detect", str(image), "--t-min", "0"])  # every window: out of memory
    assert result.exit_code == 2 and "'--t-min': 0.0 is not in the range 0<x<=1" in result.stderr


@pytest.mark.parametrize(
    "args",
    [
        ["filter", "TOUR", "--min-distance-m", "nan"],  # NaN passes every range check
        ["filter", "TOUR", "--min-distance-m", "inf"],  # a finite setting in tour.toml too
        ["detect", "TOUR/images/0.jpg", "--t-min", "nan"],
        ["simulate", "-o", "TOUR/sim", "--gps-sigma-m", "nan"],  # had written a tour of NaN fixes
        ["train", "forest", "--examples", "TOUR", "-o", "TOUR/m", "--t-c-shrink", "inf"],
    ],
)
def test_cli_nan_or_inf_for_a_number_is_a_usage_error(tmp_path: Path, args: list[str]) -> None:
    tour = write_tour(tmp_path / "tour", "")
    result = CliRunner().invoke(cli, [a.replace("TOUR", str(tour)) for a in args])
    assert result.exit_code == 2 and f"{args[-1]!r} is not a finite number" in result.stderr
    assert not (tour / "sim").exists() and not (tour / "m").exists()


def test_the_tour_format_documents_every_key_with_its_range() -> None:
    lines = DOCS.read_text(encoding="utf-8").splitlines()
    for cls in TABLES.values():
        for key, rule in rules(cls).items():
            row = [line for line in lines if line.startswith(f"| `{key}` |")]
            assert len(row) == 1 and rule.text() in row[0], key


def test_an_option_of_a_setting_whose_inf_means_no_limit_takes_inf_but_not_nan() -> None:
    import click

    kind = option_type(FilterConfig, "min_frames_every_m")
    assert kind.convert("inf", None, None) == float("inf") and kind.convert("15", None, None) == 15.0
    with pytest.raises(click.BadParameter, match="'nan' is not a number"):
        kind.convert("nan", None, None)
