from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from tour_folders import LAT0, LON0, M_PER_DEG_LAT, T0_S, write_gps, write_tour

from geosigns.ingest import load_tour
from geosigns.ingest.heading import aid_frame_headings, heading_series, interp_circular_deg


def test_heading_is_held_below_the_speed_threshold() -> None:
    course = np.array([80.0, 90.0, 200.0, 10.0, 300.0, 0.0, 5.0])
    speed = np.array([4.0, 4.0, 0.2, 0.3, 0.1, 3.0, 3.0])
    np.testing.assert_allclose(heading_series(course, speed), [80, 90, 90, 90, 90, 0, 5])


def test_heading_before_the_first_movement_takes_the_first_moving_course() -> None:
    held = heading_series(np.array([10.0, 200.0, 45.0]), np.array([0.0, 0.5, 2.0]))
    np.testing.assert_allclose(held, [45, 45, 45])


def test_heading_of_a_rider_who_never_moves_is_unknown() -> None:
    assert np.isnan(heading_series(np.array([1.0, 2.0]), np.array([0.1, 0.2]))).all()


def test_circular_interpolation_takes_the_short_arc() -> None:
    result = interp_circular_deg(np.array([0.5, 0.25]), np.array([0.0, 1.0]), np.array([350.0, 10.0]))
    assert result[0] == pytest.approx(0.0, abs=1e-9) or result[0] == pytest.approx(360.0)
    assert result[1] == pytest.approx(355.0, abs=0.1)


def test_stop_with_gps_jitter_keeps_the_heading_steady(tmp_path: Path) -> None:
    """East for 20 s, a 20 s stop with 2 m jitter, then north: no heading jumps during the stop."""
    write_tour(tmp_path, n_frames=58)
    rng = np.random.default_rng(0)
    t = T0_S + np.arange(60.0)
    east_m = np.minimum(t - T0_S, 20.0) * 5.0
    north_m = np.clip(t - T0_S - 40.0, 0.0, None) * 5.0
    stopped = (t - T0_S > 20) & (t - T0_S < 40)
    east_m[stopped] += rng.normal(0, 2.0, stopped.sum())
    north_m[stopped] += rng.normal(0, 2.0, stopped.sum())
    lat = LAT0 + north_m / M_PER_DEG_LAT
    lon = LON0 + east_m / (M_PER_DEG_LAT * np.cos(np.radians(LAT0)))
    write_gps(tmp_path, t, lat, lon)
    frames = load_tour(tmp_path).frames
    rel = frames["time_s"] - T0_S
    during_stop = frames["heading_deg"][(rel > 26) & (rel < 34)]
    assert during_stop.max() - during_stop.min() < 1.0
    assert abs(during_stop.mean() - 90.0) < 15.0
    np.testing.assert_allclose(frames["heading_deg"][rel < 15], 90.0, atol=1.0)
    late = frames["heading_deg"][rel > 50].to_numpy()
    assert np.all(np.minimum(late, 360 - late) < 1.0)  # north
    np.testing.assert_allclose(frames["speed_mps"][(rel > 50) & (rel < 55)], 5.0, atol=0.1)


def _turning_ride(rng: np.random.Generator, course_noise_deg: float = 4.0):  # type: ignore[no-untyped-def]
    """A rider at 5 m/s turning at 3°/s for 40 s between straight stretches: 1 Hz fixes with a noisy
    course, and a 10 Hz phone mounted tilted (up is not the z axis) whose gyroscope sees the turn."""
    t_fix = np.arange(0.0, 120.0)
    t_imu = np.arange(0.0, 120.0, 0.1)
    rate_deg = lambda t: np.where((t > 40) & (t < 80), 3.0, 0.0)  # noqa: E731
    true_heading = lambda t: 30.0 + 3.0 * np.clip(t - 40, 0, 40)  # noqa: E731
    course = (true_heading(t_fix) + rng.normal(0, course_noise_deg, len(t_fix))) % 360
    up = np.array([0.0, np.sin(np.radians(60)), np.cos(np.radians(60))])  # tilted 60° about x
    gyro = -np.radians(rate_deg(t_imu))[:, None] * up[None, :] + rng.normal(0, 0.01, (len(t_imu), 3))
    acc = 9.81 * up[None, :] + rng.normal(0, 0.5, (len(t_imu), 3))
    sensors = [pd.DataFrame({"time_s": t_imu, "x": v[:, 0], "y": v[:, 1], "z": v[:, 2]}) for v in (gyro, acc)]
    gps = pd.DataFrame({"time_s": t_fix, "course_deg": course, "speed_mps": np.full(len(t_fix), 5.0)})
    return gps, sensors[0], sensors[1], true_heading


def test_the_gyroscope_takes_the_course_noise_out_of_the_heading_whatever_the_mount() -> None:
    gps, gyroscope, accelerometer, true_heading = _turning_ride(np.random.default_rng(0))
    frames = pd.DataFrame({"time_s": np.arange(5.0, 115.0, 1.0) + 0.5})
    frames["heading_deg"] = interp_circular_deg(frames["time_s"], gps["time_s"], gps["course_deg"])
    aided, notes = aid_frame_headings(frames, gps, gyroscope, accelerometer, heading_offset_deg=0.0)
    assert notes == []
    error = lambda h: ((h - true_heading(frames["time_s"]) + 180) % 360) - 180  # noqa: E731
    course_alone = np.abs(error(frames["heading_deg"])).mean()  # about 2.3°
    assert np.abs(error(aided["heading_deg"])).mean() < 0.4 * course_alone  # about 0.55°
    # the mount offset of tour.toml still applies
    turned, _ = aid_frame_headings(frames, gps, gyroscope, accelerometer, heading_offset_deg=90.0)
    np.testing.assert_allclose((turned["heading_deg"] - aided["heading_deg"]) % 360, 90.0, atol=1e-6)


@pytest.mark.parametrize("broken", ["zeros", "flipped", "pocket"])
def test_a_gyroscope_that_does_not_follow_the_course_is_left_out_with_a_note(broken: str) -> None:
    rng = np.random.default_rng(1)
    gps, gyroscope, accelerometer, _ = _turning_ride(rng)
    xyz = ["x", "y", "z"]
    if broken == "zeros":  # some SimRa app versions record no gyroscope
        gyroscope[xyz] = 0.0
    elif broken == "flipped":  # another sign convention
        gyroscope[xyz] = -gyroscope[xyz]
    else:  # a rider's leg swinging the phone by ±15° at the pedalling rate
        gyroscope[xyz] += np.radians(15 * 2 * np.pi * 1.2) * np.cos(
            2 * np.pi * 1.2 * gyroscope[["time_s"]].to_numpy()
        ) * np.array([0, 0.87, 0.5]) + rng.normal(0, 0.3, (len(gyroscope), 3))
    frames = pd.DataFrame({"time_s": np.arange(5.0, 115.0, 1.0), "heading_deg": 0.0})
    out, notes = aid_frame_headings(frames, gps, gyroscope, accelerometer, heading_offset_deg=0.0)
    assert out["heading_deg"].eq(0.0).all()
    assert len(notes) == 1 and "frame headings come from the GPS course alone" in notes[0]


def test_frames_in_a_gap_of_the_gyroscope_keep_the_course_heading() -> None:
    gps, gyroscope, accelerometer, _ = _turning_ride(np.random.default_rng(2))
    gap = gyroscope["time_s"].between(50, 60)
    frames = pd.DataFrame({"time_s": np.arange(5.0, 115.0, 1.0), "heading_deg": -1.0})
    out, notes = aid_frame_headings(frames, gps, gyroscope[~gap], accelerometer, heading_offset_deg=0.0)
    inside_gap = frames["time_s"].between(50.5, 59.5)
    assert notes == [] and out["heading_deg"][inside_gap].eq(-1.0).all()
    assert (out["heading_deg"][~frames["time_s"].between(49.5, 60.5)] >= 0).all()
