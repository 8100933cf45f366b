import dataclasses

import numpy as np
import pytest
from filter_tours import T0_S, make_tour

from geosigns.config import FilterConfig
from geosigns.filter import filter_frames, filter_report
from geosigns.filter.motion import bump_ratio, speed_change_mps2

CFG = FilterConfig(mode="motion")  # the paper's fixed thresholds; the modes: test_filter_modes.py


def test_speed_change_is_the_smoothed_derivative() -> None:
    tour = make_tour()
    change = speed_change_mps2(tour.gps, T0_S + np.array([20.0, 42.0, 52.5, 100.0]), sigma_s=1.0)
    assert change[0] == pytest.approx(0.0, abs=1e-6)
    assert change[1] == pytest.approx(-1.0, abs=0.05)  # braking at 1 m/s²
    assert change[2] == pytest.approx(0.8, abs=0.05)  # speeding up
    assert change[3] == pytest.approx(0.0, abs=1e-6)


def test_bump_ratio_fires_at_the_jolt_only() -> None:
    tour = make_tour(bump_at_s=90.0)
    ratio = bump_ratio(tour.accelerometer, T0_S + np.array([30.0, 90.0]), 1.5, 10.0)
    assert ratio[1] > CFG.bump_k > 1.5 > ratio[0]


def test_filter_keeps_braking_and_bump_frames_and_says_why() -> None:
    table = filter_frames(make_tour(bump_at_s=90.0), CFG)
    assert list(table.columns[:4]) == ["file", "time_s", "keep", "reasons"]
    rel = table["time_s"] - T0_S
    braking = (rel > 40.5) & (rel < 43.5)
    assert table.loc[braking, "keep"].all()
    assert set(table.loc[braking, "reasons"]) == {"speed_drop"}
    assert "bump" in table.loc[(rel - 90).abs() < 1, "reasons"].str.cat()
    steady = (rel > 10) & (rel < 35)
    assert not table.loc[steady, "keep"].any()
    assert (table.loc[~table["keep"], "reasons"] == "").all()
    assert (table.loc[table["keep"], "reasons"] != "").all()


def test_without_accelerometer_only_speed_drops_are_kept() -> None:
    table = filter_frames(make_tour(accelerometer=False), CFG)
    assert table["keep"].any()
    assert set(table.loc[table["keep"], "reasons"]) == {"speed_drop"}
    assert table["bump_ratio"].isna().all()


def test_dedup_is_off_by_default_and_thins_runs_when_set() -> None:
    tour = make_tour(bump_at_s=None)
    full = filter_frames(tour, CFG)
    assert CFG.dedup_min_distance_m is None and CFG.dedup_min_turn_deg is None
    thinned = filter_frames(tour, dataclasses.replace(CFG, dedup_min_distance_m=8.0))
    assert 0 < thinned["keep"].sum() < full["keep"].sum()
    assert not (thinned["keep"] & ~full["keep"]).any()  # dedup only removes
    kept_lon = tour.frames["lon"][thinned["keep"]].to_numpy()
    assert np.all(np.diff(kept_lon) * 67_700 >= 8.0 - 1e-6)


def test_dedup_keeps_a_frame_that_turned() -> None:
    tour = make_tour(bump_at_s=None)
    frames = tour.frames.copy()
    rel = frames["time_s"] - T0_S
    frames.loc[rel > 42.6, "heading_deg"] = 45.0  # the rider turns while braking
    tour = dataclasses.replace(tour, frames=frames)
    cfg = dataclasses.replace(CFG, dedup_min_distance_m=1e6, dedup_min_turn_deg=30.0)
    kept = filter_frames(tour, cfg)
    assert kept["keep"].sum() == 2  # the first candidate, then the first after the turn
    assert kept.loc[kept["keep"], "time_s"].iat[1] - T0_S > 42.6


def test_report_counts_and_lists_kept_frames() -> None:
    report = filter_report(filter_frames(make_tour(bump_at_s=90.0), CFG))
    assert report["frames"] == 120 and report["kept"] == len(report["kept_frames"])
    assert report["reduction_factor"] == pytest.approx(120 / report["kept"], abs=0.01)
    first = report["kept_frames"][0]
    assert set(first) >= {"file", "time", "reasons"} and first["time"].endswith("+00:00")
    assert sum(report["reasons"].values()) >= report["kept"]
