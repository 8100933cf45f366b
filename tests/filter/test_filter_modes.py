"""The frame-selection modes (all / motion / adaptive), the adaptive floor and the fallbacks."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from filter_tours import T0_S, make_tour
from test_filter_cli import write_braking_tour

from geosigns.cli import cli
from geosigns.config import FilterConfig
from geosigns.filter import describe, filter_frames, filter_report, format_filter_report, track_distance_m
from geosigns.filter.select import floor_mask
from geosigns.pipeline import ProcessResult
from geosigns.records import Tour

NO_FLOOR = FilterConfig(mode="adaptive", min_frames_every_m=None)


def kept(table: pd.DataFrame) -> int:
    return int(table["keep"].sum())


def test_all_keeps_every_frame_and_motion_only_the_cues() -> None:
    tour = make_tour(bump_at_s=90.0)
    every = filter_frames(tour, FilterConfig(mode="all"))
    assert every["keep"].all() and set(every["reasons"]) == {"all"}
    motion = filter_frames(tour, FilterConfig(mode="motion"))
    assert 0 < kept(motion) < 20
    assert set(";".join(motion.loc[motion["keep"], "reasons"]).split(";")) == {"speed_drop", "bump"}
    assert (every["mode"] == "all").all() and (motion["cues"] == "speed_drop+bump").all()


@pytest.mark.parametrize("target", [2.0, 5.0, 10.0])
def test_adaptive_reaches_the_target_reduction_and_ranks_the_cues_first(target: float) -> None:
    tour = make_tour(bump_at_s=90.0)  # braking at 40-44 s, a jolt at 90 s
    table = filter_frames(tour, dataclasses.replace(NO_FLOOR, target_reduction=target))
    assert len(table) / kept(table) == pytest.approx(target, rel=0.2)
    rel = table["time_s"] - T0_S
    assert table.loc[(rel > 41) & (rel < 43), "keep"].all()  # the hardest braking ranks first
    assert "speed_drop" in table.loc[(rel > 41) & (rel < 43), "reasons"].str.cat()
    assert "bump" in table.loc[(rel - 90).abs() < 1, "reasons"].str.cat()
    report = filter_report(table)
    assert report["mode"] == "adaptive" and report["threshold_score"] > 0
    assert set(report["reasons"]) <= {"speed_drop", "bump", "time"}


def test_adaptive_keeps_its_share_without_accelerometer() -> None:
    table = filter_frames(make_tour(accelerometer=False), dataclasses.replace(NO_FLOOR, target_reduction=5.0))
    assert (table["cues"] == "speed_drop").all()
    assert len(table) / kept(table) == pytest.approx(5.0, rel=0.2)
    assert table["bump_ratio"].isna().all()


def _without_speed(tour: Tour, positions: bool = True) -> Tour:
    gps, frames = tour.gps.assign(speed_mps=np.nan), tour.frames.assign(speed_mps=np.nan)
    if not positions:
        gps, frames = gps.assign(lon=13.4), frames.assign(lon=13.4)
        gps = gps.iloc[:1]
    return dataclasses.replace(tour, gps=gps, frames=frames)


def test_without_gps_speed_the_speed_cue_comes_from_the_positions() -> None:
    tour = _without_speed(make_tour(accelerometer=False))
    table = filter_frames(tour, dataclasses.replace(NO_FLOOR, target_reduction=5.0))
    assert (table["cues"] == "speed_drop").all()
    assert len(table) / kept(table) == pytest.approx(5.0, rel=0.2)
    rel = table["time_s"] - T0_S
    assert table.loc[(rel > 41) & (rel < 43), "keep"].all()  # still the braking


def test_without_any_cue_frames_are_kept_evenly_in_time() -> None:
    tour = _without_speed(make_tour(accelerometer=False), positions=False)
    table = filter_frames(tour, FilterConfig(target_reduction=6.0))
    reasons = table.loc[table["keep"], "reasons"]
    assert (table["cues"] == "none").all() and set(reasons.iloc[1:-1]) == {"time"}
    assert table["keep"].iat[0] and table["keep"].iat[-1] and set(reasons.iloc[[0, -1]]) == {"floor"}
    assert kept(table) == 20
    gaps = np.diff(table.loc[table["keep"], "time_s"])
    assert gaps.max() <= 7.0
    assert kept(filter_frames(tour, FilterConfig(mode="motion"))) == 0  # motion alone keeps nothing


@pytest.mark.parametrize("mode", ["adaptive", "motion", "all"])
def test_a_tour_of_two_frames_keeps_both(mode: str) -> None:
    tour = make_tour(accelerometer=False)
    tour = dataclasses.replace(tour, frames=tour.frames.iloc[[10, 11]].reset_index(drop=True))
    table = filter_frames(tour, FilterConfig(mode=mode))
    assert table["keep"].all()
    assert set(table["reasons"]) == ({"all"} if mode == "all" else {"short_tour"})


def test_the_floor_bounds_the_distance_between_kept_frames() -> None:
    tour = make_tour(bump_at_s=90.0)
    cfg = dataclasses.replace(NO_FLOOR, target_reduction=100.0, min_frames_every_m=20.0)
    table = filter_frames(tour, cfg)
    distance = track_distance_m(tour.frames)[table["keep"].to_numpy()]
    assert np.diff(distance).max() <= 20.0 + 1e-6 and distance[0] == 0.0  # the first frame is kept
    # both ends are kept, so no stretch after the last kept frame escapes the floor
    assert table["keep"].iat[0] and table["keep"].iat[-1] and table["reasons"].iat[0] == "floor"
    assert "floor" in table["reasons"].str.cat()
    # the floor wins over the budget: 120 frames / 100 = 1, but ~500 m need ~25 frames
    assert kept(table) > 20


def test_the_time_floor_bounds_the_time_between_kept_frames() -> None:
    tour = make_tour(bump_at_s=None)
    cfg = dataclasses.replace(NO_FLOOR, target_reduction=50.0, min_frames_every_s=10.0)
    times = filter_frames(tour, cfg).query("keep")["time_s"].to_numpy()
    assert np.diff(times).max() <= 10.0 and times[0] - tour.frames["time_s"].iat[0] <= 10.0


def test_floor_mask_keeps_both_sides_of_a_jump_and_the_ends_and_adds_nothing_when_off() -> None:
    distance = np.array([0.0, 5.0, 10.0, 60.0, 65.0])
    time_s = np.arange(5.0)
    added = floor_mask(distance, time_s, np.zeros(5, dtype=bool), 20.0, None)
    assert added.tolist() == [True, False, True, True, True]
    # ends already kept are not added again; the time floor keeps the ends too
    ends = np.array([True, False, False, False, True])
    assert floor_mask(distance, time_s, ends, 20.0, None).tolist() == [False, False, True, True, False]
    assert floor_mask(distance, time_s, np.zeros(5, dtype=bool), None, 10.0).tolist() == [1, 0, 0, 0, 1]
    assert not floor_mask(distance, time_s, np.zeros(5, dtype=bool), None, None).any()
    assert not floor_mask(distance, time_s, np.zeros(5, dtype=bool), math.inf, None).any()  # tour.toml: inf


def test_the_default_keeps_far_more_than_motion_on_a_smooth_ride() -> None:
    tour = make_tour(bump_at_s=None)
    smooth = tour.gps.assign(speed_mps=5.0)  # no braking at all: the motion filter keeps nothing
    tour = dataclasses.replace(tour, gps=smooth, accelerometer=None)
    assert kept(filter_frames(tour, FilterConfig(mode="motion"))) == 0
    table = filter_frames(tour, FilterConfig())
    assert kept(table) >= len(table) / FilterConfig().target_reduction * 0.8


def test_the_report_and_its_lines_say_mode_and_cues() -> None:
    report = filter_report(filter_frames(make_tour(accelerometer=False), FilterConfig()))
    assert report["cues"] == "speed_drop" and report["mode"] == "adaptive"
    assert describe(report) == f"adaptive (speed_drop), kept {report['kept']} of 120"
    assert format_filter_report(report).startswith(
        f"adaptive (speed_drop), kept {report['kept']} of 120 frames"
    )


def test_process_summary_names_mode_and_cues() -> None:
    filter_report = {"mode": "adaptive", "cues": "speed_drop+bump", "frames": 359, "kept": 72, "wall_s": 0.1}
    text = ProcessResult(Path("out"), {"ride": {"filter": filter_report}}).summary()
    assert "filter    adaptive (speed_drop+bump), kept 72 of 359 (0.1 s)" in text


# --- the command line --------------------------------------------------------------------------------


def test_frames_option_sets_the_mode_over_tour_toml(tmp_path: Path) -> None:
    write_braking_tour(tmp_path)
    (tmp_path / "tour.toml").write_text('[filter]\nmode = "all"\n')
    from_toml = json.loads(CliRunner().invoke(cli, ["filter", str(tmp_path), "--format", "json"]).stdout)
    assert from_toml["mode"] == "all" and from_toml["kept"] == 60
    result = CliRunner().invoke(cli, ["filter", str(tmp_path), "--format", "json", "--frames", "adaptive"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["mode"] == "adaptive" and report["cues"] == "speed_drop" and 10 <= report["kept"] <= 30


@pytest.mark.parametrize("command", ["filter", "process"])
def test_a_bad_frames_value_is_a_usage_error(tmp_path: Path, command: str) -> None:
    write_braking_tour(tmp_path)
    args = [command, str(tmp_path), "--frames", "some"] + (
        ["-o", str(tmp_path / "out")] * (command == "process")
    )
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2 and "'some' is not one of 'adaptive', 'motion', 'all'" in result.output


def test_a_bad_mode_in_tour_toml_is_one_line_exit_1(tmp_path: Path) -> None:
    write_braking_tour(tmp_path)
    (tmp_path / "tour.toml").write_text('[filter]\nmode = "some"\n')
    result = CliRunner().invoke(cli, ["filter", str(tmp_path)])
    assert result.exit_code == 1 and "[filter] mode = 'some'" in result.output


def test_the_mode_is_fingerprinted_and_in_the_stage_report(tmp_path: Path) -> None:
    (tmp_path / "tour").mkdir()
    tour, out = write_braking_tour(tmp_path / "tour"), tmp_path / "out"
    assert CliRunner().invoke(cli, ["filter", str(tour), "-o", str(out), "--frames", "motion"]).exit_code == 0
    stage = json.loads((out / "reports" / "filter.json").read_text())
    assert stage["mode"] == "motion" and stage["cues"] == "speed_drop" and stage["kept"] > 0
    assert set(pd.read_csv(out / "filter.csv").columns) >= {"score", "mode", "cues", "speed_change_mps2"}
    other = CliRunner().invoke(cli, ["filter", str(tour), "-o", str(out), "--frames", "all"])
    assert other.exit_code == 1 and "--force" in other.output  # another mode: other inputs


def test_inspect_says_which_cues_the_filter_runs(tmp_path: Path) -> None:
    write_braking_tour(tmp_path)
    text = CliRunner().invoke(cli, ["inspect", str(tmp_path)])
    assert text.exit_code == 0, text.output
    assert "filter:        adaptive (speed_drop), kept " in text.stdout
    summary = json.loads(CliRunner().invoke(cli, ["inspect", str(tmp_path), "--format", "json"]).stdout)
    assert summary["filter"]["cues"] == "speed_drop" and summary["filter"]["frames"] == 60


def test_time_fill_takes_as_many_frames_as_asked_when_they_bunch() -> None:
    """Frames bunched in time give two evenly spaced targets one nearest frame: the fill had kept
    fewer frames than its share of the budget."""
    from geosigns.filter.select import spread_in_time

    t = np.array([0.0, 1.0, 2.0, 100.0])
    assert spread_in_time(t, np.ones(4, bool), 3).tolist() == [True, False, True, True]
    even = spread_in_time(np.arange(1000.0), np.ones(1000, bool), 10)
    assert np.flatnonzero(even).tolist() == [50, 150, 250, 350, 450, 549, 649, 749, 849, 949]
    bunched = np.r_[np.arange(10.0) * 0.01, 50.0, 51.0, 200.0]
    free = np.ones(len(bunched), bool)
    free[11] = False
    chosen = spread_in_time(bunched, free, 8)
    assert chosen.sum() == 8 and not chosen[11]
