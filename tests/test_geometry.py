"""The shared geometry and time helpers (geosigns/geometry.py)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from pyproj import Geod

from geosigns.geometry import (
    LocalFrame,
    angle_diff_deg,
    angle_of_view_deg,
    circular_mean_deg,
    focal_length_px,
    iso_utc,
    iso_utc_ms,
    iso_utc_ms_series,
    local_transformer,
    local_xy_m,
)

GEOD = Geod(ellps="WGS84")


def test_local_frame_keeps_distances_and_bearings_from_the_origin() -> None:
    frame = LocalFrame(52.5, 13.4)
    east, north = np.array([0.0, 300.0, -1200.0, 2500.0]), np.array([0.0, 400.0, 50.0, -3000.0])
    lon, lat = frame.to_lonlat(east, north)
    assert (lon[0], lat[0]) == pytest.approx((13.4, 52.5))
    az, _, dist = GEOD.inv(np.full(3, 13.4), np.full(3, 52.5), lon[1:], lat[1:])
    assert dist == pytest.approx(np.hypot(east[1:], north[1:]), rel=1e-9)  # equidistant from the origin
    assert az == pytest.approx(np.degrees(np.arctan2(east[1:], north[1:])), abs=1e-7)
    back = frame.to_local(lon, lat)
    assert np.allclose(back[0], east, atol=1e-6) and np.allclose(back[1], north, atol=1e-6)


def test_local_transformer_is_the_local_frame() -> None:
    t = local_transformer(48.1, 11.6)
    assert t.transform(11.61, 48.11) == LocalFrame(48.1, 11.6).transformer.transform(11.61, 48.11)


def test_equirectangular_plane_agrees_with_the_ellipsoid_over_short_steps() -> None:
    lat, lon = np.array([52.5, 52.5009]), np.array([13.4, 13.4015])
    x, y = local_xy_m(lat, lon, 52.5, 13.4)
    assert (x[0], y[0]) == (0.0, 0.0)
    _, _, dist = GEOD.inv(lon[0], lat[0], lon[1], lat[1])
    assert math.hypot(x[1], y[1]) == pytest.approx(dist, rel=4e-3)  # a sphere: ~0.3 % at this latitude


@pytest.mark.parametrize("hfov_deg", [30.0, 60.0, 90.0, 120.0])
def test_focal_length_and_angle_of_view_are_inverse(hfov_deg: float) -> None:
    f = focal_length_px(hfov_deg, 1280)
    assert angle_of_view_deg(f, 1280) == pytest.approx(hfov_deg, rel=1e-12)
    assert focal_length_px(90.0, 1000) == pytest.approx(500.0)


def test_angle_of_view_of_a_phone_lens() -> None:
    assert angle_of_view_deg(26.0, 36.0) == pytest.approx(69.39, abs=0.01)  # 26 mm full-frame equivalent


@pytest.mark.parametrize(
    ("a", "b", "diff"), [(350.0, 10.0, 20.0), (10.0, 710.0, 20.0), (0.0, 180.0, 180.0), (5.0, 5.0, 0.0)]
)
def test_angle_difference_is_the_shorter_arc(a: float, b: float, diff: float) -> None:
    assert float(angle_diff_deg(a, b)) == pytest.approx(diff)
    assert float(angle_diff_deg(b, a)) == pytest.approx(diff)


def test_angle_difference_of_arrays_and_nan() -> None:
    out = angle_diff_deg(np.array([0.0, 90.0, np.nan]), 270.0)
    assert out[:2] == pytest.approx([90.0, 180.0]) and np.isnan(out[2])


def test_utc_text() -> None:
    t = 1780308000.25  # 2026-06-01 10:00:00.25 UTC
    assert iso_utc(t) == "2026-06-01T10:00:00+00:00"
    assert iso_utc(t, timespec="auto") == "2026-06-01T10:00:00.250000+00:00"
    assert iso_utc_ms(t) == "2026-06-01T10:00:00.250Z"
    series = iso_utc_ms_series(pd.Series([t, t + 1.5], index=[7, 9]))
    assert list(series.index) == [7, 9]
    assert series.tolist() == ["2026-06-01T10:00:00.250Z", "2026-06-01T10:00:01.750Z"]


def test_the_mean_of_compass_angles_goes_across_north() -> None:
    assert circular_mean_deg(np.array([340.0, 0.0])) == pytest.approx(350.0)
    assert float(angle_diff_deg(circular_mean_deg(np.array([359.0, 1.0])), 0.0)) == pytest.approx(
        0.0, abs=1e-9
    )
    assert circular_mean_deg(np.array([90.0, 90.0, 180.0])) == pytest.approx(np.degrees(np.arctan2(2, -1)))


def test_nearest_gap_is_the_time_to_the_closest_of_a_sorted_series() -> None:
    from geosigns.geometry import nearest_gap_s

    gaps = nearest_gap_s(np.array([0.0, 10.0, 30.0]), np.array([-5.0, 4.0, 6.0, 10.0, 50.0]))
    np.testing.assert_allclose(gaps, [5.0, 4.0, 4.0, 0.0, 20.0])
    np.testing.assert_allclose(nearest_gap_s(np.array([3.0]), np.array([0.0, 7.0])), [3.0, 4.0])
