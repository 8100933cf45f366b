import logging

import numpy as np
import pandas as pd
import pytest
from localize_ride import CAMERA, TrueSign, ride

from geosigns.catalogue import load_catalogue
from geosigns.detect.boxes import PART_BONUS
from geosigns.errors import GeosignsError
from geosigns.localize.project import (
    MAX_SCORE,
    check_detections,
    distance_from_size_m,
    filter_by_gps_accuracy,
    geodesic_distance_m,
    gps_accuracy_threshold_m,
    project_detections,
    read_detections,
    relative_bearing_deg,
)
from geosigns.records import Camera

CAT = load_catalogue()


def test_relative_bearing_models_agree_at_centre_and_edges_but_not_between() -> None:
    x = np.array([0.0, 640.0, 1280.0, 320.0])
    pinhole = relative_bearing_deg(x, 1280, 60.0, "pinhole")
    paper = relative_bearing_deg(x, 1280, 60.0, "paper")
    np.testing.assert_allclose(pinhole[:3], [-30.0, 0.0, 30.0], atol=1e-9)
    np.testing.assert_allclose(paper[:3], [-30.0, 0.0, 30.0], atol=1e-9)
    assert paper[3] == pytest.approx(-15.0)
    assert pinhole[3] == pytest.approx(-np.degrees(np.arctan(0.5 * np.tan(np.radians(30.0)))))
    assert pinhole[3] - paper[3] == pytest.approx(-1.10, abs=0.01)


def test_distance_is_depth_and_range_divides_by_cosine() -> None:
    focal_px = 1280 / (2 * np.tan(np.radians(30.0)))
    box_px = focal_px * 0.6 / 10.0  # a 0.6 m sign at 10 m depth
    assert distance_from_size_m(box_px, 0.6, 1280, 60.0) == pytest.approx(10.0)
    assert distance_from_size_m(box_px, 0.6, 1280, 60.0, relative_bearing=60.0) == pytest.approx(20.0)


def test_pinhole_projection_of_true_boxes_lands_on_the_sign() -> None:
    frames, detections, truth = ride([TrueSign("DE:240", 80.0, 4.0)])
    obs = project_detections(frames, detections, CAT, CAMERA)
    assert len(obs) == len(detections) > 5
    error = geodesic_distance_m(truth.lat[0], truth.lon[0], obs.geometry.y, obs.geometry.x)
    assert error.max() < 0.02
    paper = project_detections(frames, detections, CAT, CAMERA, projection="paper")
    paper_error = geodesic_distance_m(truth.lat[0], truth.lon[0], paper.geometry.y, paper.geometry.x)
    assert paper_error.max() > 0.3  # the linear model is biased off-axis
    assert (obs["bearing_deg"] > 90.0).all()  # the sign is to the right of an eastbound rider
    assert obs.crs == "EPSG:4326"


def test_each_observation_says_how_high_above_a_level_camera_its_box_centre_is() -> None:
    # a 0.6 m face whose top edge is 1.6 m above the camera: its centre 1.3 m, at every depth and off-axis
    frames, detections, _ = ride([TrueSign("DE:240", 80.0, 6.0, above_m=1.6)])
    obs = project_detections(frames, detections, CAT, CAMERA)
    np.testing.assert_allclose(obs["above_camera_m"], 1.3, atol=0.02)
    unknown = project_detections(frames, detections, CAT, Camera(hfov_deg=60.0, image_width_px=1280))
    assert unknown["above_camera_m"].isna().all()  # no image height, no height


def test_detections_of_unknown_files_are_skipped_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    frames, detections, _ = ride([TrueSign("DE:240", 80.0, 4.0)])
    extra = detections.iloc[:1].assign(file="elsewhere.jpg")
    with caplog.at_level(logging.WARNING):
        obs = project_detections(frames, pd.concat([detections, extra]), CAT, CAMERA)
    assert len(obs) == len(detections)
    assert "elsewhere.jpg" in caplog.text


def test_projection_needs_the_image_width() -> None:
    frames, detections, _ = ride([TrueSign("DE:240", 80.0, 4.0)])
    with pytest.raises(GeosignsError, match="image_width_px"):
        project_detections(frames, detections, CAT, Camera(hfov_deg=60.0))
    with pytest.raises(GeosignsError, match="projection"):
        project_detections(frames, detections, CAT, CAMERA, projection="fisheye")


def test_check_detections_names_what_is_wrong() -> None:
    good = pd.DataFrame(
        [["a.jpg", "DE:240", 0.9, 1, 2, 30, 40]], columns=["file", "class", "score", "x1", "y1", "x2", "y2"]
    )
    assert check_detections(good, CAT)["x2"].dtype.kind == "f"
    with pytest.raises(GeosignsError, match=r"lacks column.*score"):
        check_detections(good.drop(columns="score"), CAT)
    with pytest.raises(GeosignsError, match=r"DE:999.*not in the sign catalogue"):
        check_detections(good.assign(**{"class": "DE:999"}), CAT)
    with pytest.raises(GeosignsError, match="line 2"):
        check_detections(good.assign(x2=0), CAT)
    with pytest.raises(GeosignsError, match="line 2"):
        check_detections(good.assign(score="high"), CAT)
    # an empty file cell had been an internal error; a score of 1e308 wrote `Infinity` into signs.geojson
    with pytest.raises(GeosignsError, match="line 2: the file is empty"):
        check_detections(good.assign(file=None), CAT)
    with pytest.raises(GeosignsError, match=r"line 2: score 90 is not in \[0, 1.2\]"):
        check_detections(good.assign(score=90.0), CAT)
    assert check_detections(good.assign(score=MAX_SCORE), CAT)["score"].iloc[0] == 1.2
    assert MAX_SCORE == 1.0 + PART_BONUS  # a probability and the parts bonus


def test_read_detections_reports_missing_and_empty_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(GeosignsError, match="does not exist"):
        read_detections(tmp_path / "none.csv", CAT)
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(GeosignsError, match="not a detections CSV"):
        read_detections(tmp_path / "empty.csv", CAT)
    (tmp_path / "ok.csv").write_text("file,class,score,x1,y1,x2,y2\na.jpg,DE:240,0.5,1,2,3,4\n")
    assert read_detections(tmp_path / "ok.csv", CAT).loc[0, "class"] == "DE:240"


def test_gps_filter_defaults_to_the_tour_mean_and_keeps_unknown_accuracy() -> None:
    frames = pd.DataFrame({"gps_accuracy_m": [2.0, 4.0, 6.0, np.nan]})
    assert gps_accuracy_threshold_m(frames, None) == pytest.approx(4.0)
    assert gps_accuracy_threshold_m(frames, 3.0) == 3.0
    assert gps_accuracy_threshold_m(frames.iloc[3:], None) is None
    obs = pd.DataFrame({"gps_accuracy_m": [2.0, 4.0, 6.0, np.nan]})
    kept = filter_by_gps_accuracy(obs, 4.0)  # type: ignore[arg-type]
    assert kept["gps_accuracy_m"].tolist()[:2] == [2.0, 4.0] and len(kept) == 3


def test_a_sign_turned_away_is_ranged_by_its_height() -> None:
    frames, detections, truth = ride([TrueSign("DE:240", 80.0, 4.0)])
    centre = (detections["x1"] + detections["x2"]) / 2
    half = (detections["x2"] - detections["x1"]) / 2 * np.cos(np.radians(50.0))  # turned 50°
    turned = detections.assign(x1=centre - half, x2=centre + half)
    obs = project_detections(frames, turned, CAT, CAMERA)
    error = geodesic_distance_m(truth.lat[0], truth.lon[0], obs.geometry.y, obs.geometry.x)
    assert error.max() < 0.05
    paper = project_detections(frames, turned, CAT, CAMERA, projection="paper")
    assert (paper["distance_m"] > 1.4 * obs["distance_m"]).all()  # width alone: 1/cos 50° too far


def test_a_sign_turned_toward_the_camera_off_axis_is_ranged_by_its_height() -> None:
    """Its near edge is closer: the box is up to 1 / cos(off-axis angle) wider, not higher."""
    frames, detections, _ = ride([TrueSign("DE:240", 80.0, 4.0)])
    obs = project_detections(frames, detections, CAT, CAMERA)
    off_axis = np.radians(np.abs(((obs["bearing_deg"] - obs["camera_heading_deg"] + 180) % 360) - 180))
    assert off_axis.max() > np.radians(5.0)  # the test needs signs seen off-axis
    centre = (detections["x1"] + detections["x2"]) / 2
    half = (detections["x2"] - detections["x1"]) / 2 / np.cos(off_axis)  # turned to face the camera
    facing = detections.assign(x1=centre - half, x2=centre + half)
    faced = project_detections(frames, facing, CAT, CAMERA)
    np.testing.assert_allclose(faced["distance_m"], obs["distance_m"], rtol=1e-6)
    wider = detections.assign(x1=centre - 1.05 * half, x2=centre + 1.05 * half)  # wider than any turn
    assert (project_detections(frames, wider, CAT, CAMERA)["distance_m"] < obs["distance_m"]).all()
