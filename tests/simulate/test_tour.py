"""The tour simulator: pinhole geometry, realistic GPS, consistent sensors, determinism, CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from pyproj import Geod

from geosigns.catalogue import load_catalogue
from geosigns.cli import cli
from geosigns.errors import GeosignsError, OutputExistsError
from geosigns.export.geojson import read_geojson
from geosigns.geometry import LocalFrame
from geosigns.simulate.tour import (
    Scene,
    SignPost,
    SimulationConfig,
    build_panels,
    gauss_markov,
    mapillary_posts,
    render_frame,
    simulate_gps,
    simulate_imu,
    simulate_tour,
    truth_boxes,
)
from geosigns.simulate.trajectory import Trajectory, ride_trajectory, synthetic_trajectory

CATALOGUE = load_catalogue()
CFG = SimulationConfig(hfov_deg=60.0, image_width_px=960, image_height_px=540, camera_height_m=1.1)
CAMERA = CFG.camera
SMALL = SimulationConfig(seed=3, n_frames=25, image_width_px=192, image_height_px=108)
ORIGIN = LocalFrame(52.5, 13.4)


def _one_sign_box(code: str, distance_m: float, bearing_deg: float, facing_deg: float) -> tuple[float, ...]:
    """The true box of one sign at a distance/bearing from a camera at the origin looking north."""
    b = np.radians(bearing_deg)
    post = SignPost(0, distance_m * np.sin(b), distance_m * np.cos(b), facing_deg, (code,))
    # bottom edge so that the face's centre sits at camera height: v_centre = image centre
    cfg = SimulationConfig(sign_bottom_m=CFG.camera_height_m - CATALOGUE[code].height_mm / 2000)
    panels = build_panels([post], CATALOGUE, cfg, np.random.default_rng(0))
    boxes = truth_boxes(CAMERA, (0.0, 0.0, 0.0), panels, cfg)
    assert len(boxes) == 1
    return boxes[0][1]


def test_sign_ahead_projects_to_the_paper_distance() -> None:
    x1, y1, x2, y2 = _one_sign_box("DE:240", 20.0, 0.0, 180.0)
    width = x2 - x1
    assert (x1 + x2) / 2 == pytest.approx(480.0, abs=1e-6)
    assert (y1 + y2) / 2 == pytest.approx(270.0, abs=1e-6)
    # paper: t_d = f·t_w·i_w/(b_w·s_w) with f/s_w = 1/(2·tan(hfov/2))
    t_d = 0.6 * 960 / (width * 2 * np.tan(np.radians(30.0)))
    assert t_d == pytest.approx(20.0, rel=1e-6)
    assert width == pytest.approx(CAMERA.focal_px * 0.6 / 20.0, rel=1e-6)


@pytest.mark.parametrize("bearing_deg", [-20.0, 8.0, 15.0, 25.0])
def test_sign_off_axis_projects_to_its_bearing(bearing_deg: float) -> None:
    # a face parallel to the image plane (facing south, camera looks north) keeps width = f·w/depth
    x1, _, x2, _ = _one_sign_box("DE:267", 15.0, bearing_deg, 180.0)
    centre = (x1 + x2) / 2
    rel = centre / 960 - 0.5
    exact = np.degrees(np.arctan(2 * rel * np.tan(np.radians(30.0))))
    assert exact == pytest.approx(bearing_deg, abs=0.05)
    # the paper's linear form Δt_h = α·(b_x/i_w − 0.5) is off by at most ~1.1° for a 60° lens
    assert 60.0 * rel == pytest.approx(bearing_deg, abs=1.2)
    depth = 15.0 * np.cos(np.radians(bearing_deg))
    assert x2 - x1 == pytest.approx(CAMERA.focal_px * 0.6 / depth, rel=0.01)


def test_sign_seen_at_an_angle_is_foreshortened() -> None:
    frontal = _one_sign_box("DE:237", 15.0, 0.0, 180.0)
    turned = _one_sign_box("DE:237", 15.0, 0.0, 180.0 + 50.0)
    ratio = (turned[2] - turned[0]) / (frontal[2] - frontal[0])
    assert ratio == pytest.approx(np.cos(np.radians(50.0)), abs=0.03)
    assert turned[3] - turned[1] == pytest.approx(frontal[3] - frontal[1], rel=0.02)


@pytest.mark.parametrize(
    ("distance_m", "bearing_deg", "facing_deg"),
    [
        (45.0, 0.0, 180.0),  # beyond max_distance_m
        (10.0, 180.0, 0.0),  # behind the camera
        (10.0, 0.0, 90.0),  # seen edge-on
        (10.0, 0.0, 0.0),  # its back
        (10.0, 29.0, 180.0),  # cut by the image border
    ],
)
def test_invisible_signs_get_no_box(distance_m: float, bearing_deg: float, facing_deg: float) -> None:
    b = np.radians(bearing_deg)
    post = SignPost(0, distance_m * np.sin(b), distance_m * np.cos(b), facing_deg, ("DE:237",))
    panels = build_panels([post], CATALOGUE, CFG, np.random.default_rng(0))
    assert truth_boxes(CAMERA, (0.0, 0.0, 0.0), panels, CFG) == []


def test_plate_hangs_under_its_main_sign_and_joins_the_osm_value() -> None:
    post = SignPost(0, 0.0, 12.0, 180.0, ("DE:239", "DE:1022-10"))
    assert post.traffic_sign == "DE:239,1022-10"
    panels = build_panels([post], CATALOGUE, CFG, np.random.default_rng(0))
    boxes = dict((p.sign.code, box) for p, box in truth_boxes(CAMERA, (0.0, 0.0, 0.0), panels, CFG))
    main, plate = boxes["DE:239"], boxes["DE:1022-10"]
    assert main[3] < plate[1]  # the plate's top is below the main sign's bottom
    assert plate[1] - main[3] == pytest.approx(CAMERA.focal_px * 0.05 / 12.0, rel=0.05)
    assert plate[3] - plate[1] == pytest.approx(0.75 * (main[3] - main[1]), rel=0.02)


def test_rendered_sign_fills_its_true_box() -> None:
    post = SignPost(0, 1.5, 12.0, 180.0, ("DE:267",))
    panels = build_panels([post], CATALOGUE, CFG, np.random.default_rng(0))
    ((_, (x1, y1, x2, y2)),) = truth_boxes(CAMERA, (0.0, 0.0, 0.0), panels, CFG)
    no_scenery = np.empty((0, 2, 2))
    drawn = render_frame(CAMERA, (0.0, 0.0, 0.0), Scene(panels, [], no_scenery), np.random.default_rng(0))
    empty = render_frame(CAMERA, (0.0, 0.0, 0.0), Scene([], [], no_scenery), np.random.default_rng(0))
    cx, cy, r = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) / 2
    red = (slice(round(cy - 0.6 * r), round(cy - 0.3 * r)), slice(round(cx - 0.2 * r), round(cx + 0.2 * r)))
    b, g, rr = drawn[red].reshape(-1, 3).mean(axis=0)
    assert rr > 140 and rr > 2 * g and rr > 2 * b
    bar = (
        slice(round(cy - 0.05 * r), round(cy + 0.05 * r) + 1),
        slice(round(cx - 0.6 * r), round(cx + 0.6 * r)),
    )
    assert drawn[bar].mean() > 200  # the white bar across the middle
    outside = (slice(round(y1) - 8, round(y1) - 3), slice(round(x1) - 8, round(x2) + 8))
    assert np.abs(empty[outside].astype(int) - drawn[outside]).max() < 10


def test_gauss_markov_is_time_correlated_with_the_given_sigma() -> None:
    series = gauss_markov(np.random.default_rng(1), 40_000, 1.0, 2.0, 30.0)
    lag1 = np.corrcoef(series[:-1], series[1:])[0, 1]
    assert lag1 == pytest.approx(np.exp(-1 / 30), abs=0.01)
    assert series.std() == pytest.approx(2.0, rel=0.1)


def test_gps_error_is_realistic() -> None:
    traj = synthetic_trajectory(np.random.default_rng(2), 6000.0, ORIGIN)
    t = np.arange(1.0, 5999.0)
    table, err, outliers = simulate_gps(traj, t, SimulationConfig(gps_sigma_m=3.0), np.random.default_rng(2))
    radial = np.hypot(err[:, 0], err[:, 1])
    assert np.sqrt(np.mean(radial[~outliers] ** 2)) == pytest.approx(3.0, rel=0.15)
    assert 0.008 < outliers.mean() < 0.025
    assert (radial[outliers] > 5.0).mean() > 0.9
    pairs = ~outliers[:-1] & ~outliers[1:]
    lag1 = np.corrcoef(err[:-1, 0][pairs], err[1:, 0][pairs])[0, 1]
    assert lag1 > 0.9  # i.i.d. noise would make fusion look far better than it is
    # the reported accuracy tracks the error's size loosely, like a phone's
    good = ~outliers
    assert np.corrcoef(table["accuracy_m"][good], radial[good])[0, 1] > 0.2
    assert 0.5 < (radial[good] <= table["accuracy_m"][good]).mean() < 0.85
    # the fixes are the true positions plus that error
    east, north = traj.frame.to_local(table["lon"].to_numpy(), table["lat"].to_numpy())
    true_e, true_n = traj.position(t)
    assert np.allclose(east - true_e, err[:, 0], atol=0.01)
    assert np.allclose(north - true_n, err[:, 1], atol=0.01)


def test_inertial_sensors_follow_the_motion() -> None:
    traj = synthetic_trajectory(np.random.default_rng(4), 120.0, ORIGIN)
    t = np.arange(1.0, 119.0, 0.1)
    acc, gyro, mag = simulate_imu(traj, t, np.random.default_rng(4))
    assert np.median(acc[:, 1]) == pytest.approx(9.81, abs=0.3)  # gravity on the phone's y axis
    turned_deg = np.degrees(np.sum(-gyro[:, 1]) * 0.1)
    true_turn_deg = np.degrees(traj.heading_samples_rad[1190] - traj.heading_samples_rad[10])
    assert turned_deg == pytest.approx(true_turn_deg, abs=8.0)
    compass = np.degrees(np.arctan2(-mag[:, 0], -mag[:, 2])) % 360
    diff = (compass - traj.heading_deg(t) + 180) % 360 - 180
    assert np.median(np.abs(diff)) < 3.0


def test_tour_is_deterministic_by_seed(tmp_path: Path) -> None:
    a = simulate_tour(tmp_path / "a", SMALL)
    b = simulate_tour(tmp_path / "b", SMALL)
    c = simulate_tour(tmp_path / "c", SimulationConfig(seed=4, n_frames=40, render=False))
    for name in ("gps.csv", "accelerometer.csv", "truth_detections.csv", "ground_truth.geojson"):
        assert (a.out_dir / name).read_bytes() == (b.out_dir / name).read_bytes()
    assert (a.out_dir / "images/frame_00020.jpg").read_bytes() == (
        b.out_dir / "images/frame_00020.jpg"
    ).read_bytes()
    assert (a.out_dir / "gps.csv").read_bytes() != (c.out_dir / "gps.csv").read_bytes()


def test_unrendered_tour_has_the_same_truth_and_sensors(tmp_path: Path) -> None:
    drawn = simulate_tour(tmp_path / "drawn", SMALL)
    fast = simulate_tour(tmp_path / "fast", dataclasses.replace(SMALL, render=False))
    for name in ("frames.csv", "gps.csv", "gyroscope.csv", "truth_detections.csv", "truth_track.csv"):
        assert (drawn.out_dir / name).read_bytes() == (fast.out_dir / name).read_bytes()
    frames = pd.read_csv(fast.out_dir / "frames.csv")
    assert all((fast.out_dir / "images" / f).stat().st_size < 1000 for f in frames["file"])  # placeholders
    assert not fast.rendered and fast.n_truth_boxes == drawn.n_truth_boxes > 0


def test_another_pass_keeps_the_world_and_renews_the_noise(tmp_path: Path) -> None:
    cfg = SimulationConfig(seed=7, n_frames=40, render=False)
    first = simulate_tour(tmp_path / "a", dataclasses.replace(cfg, noise_seed=1)).out_dir
    second = simulate_tour(tmp_path / "b", dataclasses.replace(cfg, noise_seed=2)).out_dir
    for name in ("ground_truth.geojson", "truth_track.csv", "truth_detections.csv"):
        assert (first / name).read_bytes() == (second / name).read_bytes()
    gps_a, gps_b = pd.read_csv(first / "gps.csv"), pd.read_csv(second / "gps.csv")
    assert (gps_a["lat"] - gps_b["lat"]).abs().max() * 111_320 > 0.5


def test_tour_files_are_consistent(tmp_path: Path) -> None:
    result = simulate_tour(tmp_path / "tour", SimulationConfig(seed=5, n_frames=60, render=False))
    root = result.out_dir
    frames = pd.read_csv(root / "frames.csv")
    assert list(frames.columns) == ["file", "time"] and len(frames) == 60
    gps = pd.read_csv(root / "gps.csv")
    assert list(gps.columns) == ["time", "lat", "lon", "speed_mps", "bearing_deg", "accuracy_m"]
    times = pd.to_datetime(gps["time"], format="ISO8601")
    assert times.diff().dt.total_seconds().iloc[1:].round(3).eq(1.0).all()
    assert pd.to_datetime(frames["time"].iloc[0]) - times.iloc[0] > pd.Timedelta(
        seconds=4
    )  # GPS spans the frames
    truth = read_geojson(root / "ground_truth.geojson")
    assert {"traffic_sign", "direction", "sign_id", "post_id", "post_traffic_sign"} <= set(truth.columns)
    assert len(truth) == result.n_signs and truth["post_id"].nunique() == result.n_posts >= 4
    assert truth["traffic_sign"].isin(CATALOGUE.codes).all()
    boxes = pd.read_csv(root / "truth_detections.csv")
    assert list(boxes.columns) == ["file", "class", "score", "x1", "y1", "x2", "y2", "sign_id"]
    assert boxes["sign_id"].isin(truth["sign_id"]).all()
    assert boxes["file"].isin(frames["file"]).all() and (boxes["score"] == 1.0).all()
    assert ((boxes.x2 - boxes.x1) >= 10).all() and (boxes.x2 <= 960).all() and (boxes.y1 >= 0).all()
    track = pd.read_csv(root / "truth_track.csv")
    assert list(track.columns) == ["file", "time", "lat", "lon", "heading_deg"]
    config = json.loads((root / "simulation.json").read_text())
    assert config["seed"] == 5 and config["gps_tau_s"] == 30.0


def test_signs_face_the_approaching_rider(tmp_path: Path) -> None:
    """``direction`` is the compass direction the face looks: toward the camera that sees it."""
    root = simulate_tour(tmp_path / "tour", SimulationConfig(seed=6, n_frames=60, render=False)).out_dir
    truth = read_geojson(root / "ground_truth.geojson")
    truth["sign_lon"], truth["sign_lat"] = truth.geometry.x, truth.geometry.y
    seen = (
        pd.read_csv(root / "truth_detections.csv")
        .merge(pd.read_csv(root / "truth_track.csv"), on="file")
        .merge(truth[["sign_id", "direction", "sign_lon", "sign_lat"]], on="sign_id")
    )
    assert seen["sign_id"].nunique() >= 4
    to_camera, _, _ = Geod(ellps="WGS84").inv(seen["sign_lon"], seen["sign_lat"], seen["lon"], seen["lat"])
    off = (seen["direction"] - to_camera + 180) % 360 - 180
    assert (off.abs() <= 75.5).all() and off.abs().median() < 30


def test_existing_tour_is_not_overwritten_without_force(tmp_path: Path) -> None:
    out = tmp_path / "tour"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    cfg = SimulationConfig(n_frames=3, render=False)
    with pytest.raises(OutputExistsError, match="--force"):
        simulate_tour(out, cfg)
    simulate_tour(out, cfg, force=True)
    assert (out / "mine.txt").read_text() == "keep me" and (out / "gps.csv").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["tour"]  # no scratch folder left behind


def test_bad_settings_are_clear_errors() -> None:
    with pytest.raises(GeosignsError, match="n_frames must be at least 1; hfov_deg"):
        SimulationConfig(n_frames=0, hfov_deg=0.0)


def _simra_file(path: Path, n_fixes: int = 40) -> Path:
    """A tiny SimRa ride riding east at ~5 m/s, GPS every 3 s, sensor rows between."""
    t0 = 1_612_636_748_000
    rows = []
    for i in range(n_fixes * 3):
        ms = t0 + i * 1000
        if i % 3 == 0:
            lon = 13.4 + (i * 5.0) / (111_320 * np.cos(np.radians(52.5)))
            rows.append(f"52.5,{lon:.8f},0.1,0.2,9.8,{ms},5.0,0,0,0,,,,")
        else:
            rows.append(f",,0.1,0.2,9.8,{ms},,0,0,0,,,,")
    header = (
        "lat,lon,X,Y,Z,timeStamp,acc,a,b,c,"
        "obsDistanceLeft1,obsDistanceLeft2,obsDistanceRight1,obsDistanceRight2,obsClosePassEvent"
    )
    incidents = (
        "key,lat,lon,ts,bike,childCheckBox,trailerCheckBox,pLoc,incident,i1,i2,i3,i4,i5,i6,i7,i8,i9,scary"
    )
    path.write_text(
        f"72#1\n{incidents},desc,i10\n=========================\n72#1\n{header}\n" + "\n".join(rows) + "\n"
    )
    return path


def test_ride_trajectory_follows_the_fixes(tmp_path: Path) -> None:
    pytest.importorskip("geosigns.ingest.simra", reason="reads SimRa files with the ingest adapter")
    traj = ride_trajectory(_simra_file(tmp_path / "ride"))
    t = np.arange(10.0, 100.0, 1.0)
    assert np.median(traj.speed_mps(t)) == pytest.approx(5.0, rel=0.05)
    assert np.median(traj.heading_deg(t)) == pytest.approx(90.0, abs=2.0)


def test_mapillary_signs_beside_the_route_are_used(tmp_path: Path) -> None:
    traj = Trajectory(ORIGIN, np.arange(0, 60.0, 0.1), np.arange(0, 60.0, 0.1) * 5.0, np.zeros(600))
    lon, lat = ORIGIN.to_lonlat(np.array([50.0, 100.0, 150.0, 200.0]), np.array([4.0, -3.0, 40.0, 0.2]))
    features = [
        {"type": "Feature", "properties": {"VZ": vz}, "geometry": {"type": "Point", "coordinates": [x, y]}}
        for vz, x, y in zip([237, 241, 240, 240], lon, lat, strict=True)
    ]
    layout = tmp_path / "signs.geojson"
    layout.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    posts = mapillary_posts(traj, (0.0, 59.0), layout, SimulationConfig(), np.random.default_rng(0))
    assert len(posts) == 2  # 40 m off the route and on the path itself: dropped
    assert posts[0].codes == ("DE:237",)
    assert posts[1].codes[0] in ("DE:241-30", "DE:241-31")
    assert all(abs((p.facing_deg - 270 + 180) % 360 - 180) < 25 for p in posts)  # riding east: faces west


def test_cli_writes_a_tour_that_ingest_reads(tmp_path: Path) -> None:
    ingest = pytest.importorskip("geosigns.ingest", reason="needs the ingest stage")
    out = tmp_path / "tour"
    result = CliRunner().invoke(
        cli, ["simulate", "-o", str(out), "--frames", "20", "--no-images", "--seed", "2"]
    )
    assert result.exit_code == 0, result.output
    assert "20 frames" in result.output
    tour = ingest.load_tour(out)
    assert len(tour.frames) == 20 and tour.camera.hfov_deg == 60.0 and tour.camera.image_width_px == 960
    track = pd.read_csv(out / "truth_track.csv")
    lat_err_m = (tour.frames["lat"].to_numpy() - track["lat"].to_numpy()) * 111_320
    assert np.sqrt(np.mean(lat_err_m**2)) < 15.0  # ingest positions = true track + GPS error


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["--frames", "0"], 2, "--frames"),
        (["--image-size", "960by540"], 2, "WIDTHxHEIGHT"),
        (["--hfov-deg", "200"], 2, "--hfov-deg"),
        (["--gps-tau-s", "0"], 2, "--gps-tau-s"),
        (["--synthetic", "--ride", __file__], 2, "exclude each other"),
        (["--ride", __file__], 1, "Error:"),  # not a SimRa file
    ],
)
def test_cli_rejects_bad_options(tmp_path: Path, args: list[str], code: int, message: str) -> None:
    result = CliRunner().invoke(cli, ["simulate", "-o", str(tmp_path / "t"), "--no-images", *args])
    assert result.exit_code == code, result.output
    assert message in result.output
    assert "Traceback" not in result.output


def test_cli_refuses_a_non_empty_folder(tmp_path: Path) -> None:
    (tmp_path / "x.txt").write_text("x")
    result = CliRunner().invoke(cli, ["simulate", "-o", str(tmp_path), "--no-images", "--frames", "2"])
    assert result.exit_code == 1
    assert "not empty; pass --force" in result.output
