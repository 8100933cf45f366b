"""Simulated tours as written: determinism, consistent files, refusals, the CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from pyproj import Geod

from geosigns.catalogue import load_catalogue
from geosigns.cli import cli
from geosigns.errors import GeosignsError, OutputExistsError
from geosigns.export.geojson import read_geojson
from geosigns.ingest import load_tour
from geosigns.simulate import SimulationConfig, simulate_tour

CATALOGUE = load_catalogue()
SMALL = SimulationConfig(seed=3, n_frames=25, image_width_px=192, image_height_px=108)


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


def test_sign_sizes_vary_per_post_and_shrink_the_boxes(tmp_path: Path) -> None:
    cfg = SimulationConfig(seed=5, n_frames=60, render=False)
    plain = simulate_tour(tmp_path / "plain", cfg).out_dir
    mixed = simulate_tour(tmp_path / "mixed", dataclasses.replace(cfg, sign_sizes=(0.7, 1.25))).out_dir
    # the sizes have a random stream of their own: the world and the noise stay as they were
    for name in ("truth_track.csv", "gps.csv"):
        assert (plain / name).read_bytes() == (mixed / name).read_bytes()
    truth_plain, truth = (
        read_geojson(plain / "ground_truth.geojson"),
        read_geojson(mixed / "ground_truth.geojson"),
    )
    assert (truth["post_id"] == truth_plain["post_id"]).all()
    factor = truth["width_mm"] / truth_plain["width_mm"]
    assert set(factor.round(3)) == {0.7, 1.25}
    assert (factor.groupby(truth["post_id"]).nunique() == 1).all()  # one size per post
    boxes = {
        name: pd.read_csv(root / "truth_detections.csv")
        .assign(w=lambda b: b.x2 - b.x1)
        .set_index(["file", "sign_id"])
        for name, root in (("plain", plain), ("mixed", mixed))
    }
    both = boxes["plain"][["w"]].rename(columns={"w": "w_plain"}).join(boxes["mixed"][["w"]], how="inner")
    both = both.loc[both["w_plain"] >= 30]  # whole pixels and edge clipping aside
    both["factor"] = (
        factor.groupby(truth["sign_id"]).first().reindex(both.index.get_level_values("sign_id")).to_numpy()
    )
    ratio = (both["w"] / both["w_plain"]).groupby(both["factor"].round(3)).median()
    assert set(ratio.index) == {0.7, 1.25}
    np.testing.assert_allclose(ratio.to_numpy(), ratio.index.to_numpy(), rtol=0.03)
    with pytest.raises(GeosignsError, match="sign_sizes must be one or more positive factors"):
        SimulationConfig(sign_sizes=(1.0, 0.0))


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


def test_a_camera_tilted_up_sees_the_signs_lower_and_localize_measures_the_tilt(tmp_path: Path) -> None:
    cfg = SimulationConfig(seed=5, n_frames=120, render=False)
    level = simulate_tour(tmp_path / "level", cfg).out_dir
    tilted = simulate_tour(tmp_path / "tilted", dataclasses.replace(cfg, camera_pitch_deg=5.0)).out_dir
    boxes = [pd.read_csv(r / "truth_detections.csv").set_index(["file", "sign_id"]) for r in (level, tilted)]
    both = boxes[0].merge(boxes[1], left_index=True, right_index=True, suffixes=("", "_tilted"))
    both = both.loc[(both["x2"] - both["x1"]) >= 20]
    # a ray 5 degrees less above the axis: about f * tan 5 degrees lower in the image
    focal_px = cfg.image_width_px / (2 * np.tan(np.radians(cfg.hfov_deg / 2)))
    shift = ((both["y1_tilted"] + both["y2_tilted"]) - (both["y1"] + both["y2"])) / 2
    assert shift.median() == pytest.approx(focal_px * np.tan(np.radians(5.0)), rel=0.05)
    runner = CliRunner()
    for root, pitch in ((level, 0.0), (tilted, 5.0)):
        out = tmp_path / f"{root.name}-out"
        args = ["localize", str(root), "--detections", str(root / "truth_detections.csv"), "-o", str(out)]
        assert runner.invoke(cli, args).exit_code == 0
        report = json.loads((out / "reports" / "localize.json").read_text())
        assert report["camera_pitch_deg"] == {root.name: pytest.approx(pitch, abs=0.2)}
        assert report["signs_at_implausible_height"] == 0
    with pytest.raises(GeosignsError, match="camera_pitch_deg must be between -45 and 45"):
        SimulationConfig(camera_pitch_deg=50.0)


def test_bad_settings_are_clear_errors() -> None:
    with pytest.raises(GeosignsError, match="n_frames must be at least 1; hfov_deg"):
        SimulationConfig(n_frames=0, hfov_deg=0.0)
    with pytest.raises(GeosignsError, match="gps_burst_rate must be between 0 and 1, gps_burst_s positive"):
        SimulationConfig(gps_burst_rate=0.01, gps_burst_s=0.0)


def test_cli_writes_a_tour_that_ingest_reads(tmp_path: Path) -> None:
    out = tmp_path / "tour"
    args = ["--frames", "20", "--no-images", "--seed", "2", "--pitch-deg", "4", "--gps-burst-rate", "0.05"]
    result = CliRunner().invoke(cli, ["simulate", "-o", str(out), *args])
    assert result.exit_code == 0, result.output
    assert "20 frames" in result.output
    written = json.loads((out / "simulation.json").read_text())
    assert written["camera_pitch_deg"] == 4.0 and written["gps_burst_rate"] == 0.05
    tour = load_tour(out)
    assert len(tour.frames) == 20 and tour.camera.hfov_deg == 60.0 and tour.camera.image_width_px == 960
    track = pd.read_csv(out / "truth_track.csv")
    lat_err_m = (tour.frames["lat"].to_numpy() - track["lat"].to_numpy()) * 111_320
    assert np.sqrt(np.mean(lat_err_m**2)) < 15.0  # ingest positions = true track + GPS error


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["--frames", "0"], 2, "--frames"),
        (["--image-size", "960by540"], 2, "WIDTHxHEIGHT"),
        (["--image-size", "100000x100000"], 2, "16x16 to 8192x8192"),  # 28 GiB per frame
        (["--seed", "-1"], 2, "--seed"),
        (["--noise-seed", "-1"], 2, "--noise-seed"),
        (["--hfov-deg", "200"], 2, "--hfov-deg"),
        (["--gps-tau-s", "0"], 2, "--gps-tau-s"),
        (["--gps-burst-rate", "1.5"], 2, "--gps-burst-rate"),
        (["--pitch-deg", "60"], 2, "--pitch-deg"),
        (["--sign-sizes", "0.7,big"], 2, "size (0.1 to 10) separated by commas"),
        (["--sign-sizes", "0.7,0"], 2, "size (0.1 to 10) separated by commas"),
        (["--synthetic", "--ride", __file__], 2, "exclude each other"),
        (
            ["--ride", __file__],  # not a SimRa file
            1,
            f"Error: {Path(__file__).name}: not a complete SimRa ride file (no '=====' line followed by",
        ),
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


# --- another country's catalogue -------------------------------------------------------------------

NL_CATALOGUE = """
[[sign]]
code = "NL:G11"
name = "Verplicht fietspad"
width_mm = 600
shape = "round"
colour = "blue"
border = "white"

[[sign]]
code = "NL:J24"
name = "Fietspad (waarschuwing)"
width_mm = 700
height_mm = 620
shape = "triangle"
template = "faces/nl_j24.png"

[[sign]]
code = "NL:OB54"
name = "Onderbord"
width_mm = 600
height_mm = 300
shape = "plate"
kind = "plate"
under = ["NL:G11"]
"""


def _nl_catalogue(folder: Path) -> Path:
    """Two NL main signs (a generic blue disc; a triangle from a small PNG template) and a plate."""
    (folder / "faces").mkdir(parents=True)
    tri = np.zeros((62, 70, 4), np.uint8)
    cv2.fillPoly(tri, [np.array([[35, 0], [69, 61], [0, 61]], np.int32)], (20, 200, 20, 255))  # green
    assert cv2.imwrite(str(folder / "faces" / "nl_j24.png"), tri)
    path = folder / "signs-nl.toml"
    path.write_text(NL_CATALOGUE, encoding="utf-8")
    return path


def test_another_countrys_catalogue_simulates_without_code_changes(tmp_path: Path) -> None:
    catalogue = _nl_catalogue(tmp_path / "nl")
    cfg = SimulationConfig(
        seed=5,
        n_frames=45,
        image_width_px=480,
        image_height_px=270,
        plate_probability=1.0,
        catalogue=catalogue,
    )
    result = simulate_tour(tmp_path / "tour", cfg)
    root = result.out_dir
    truth = read_geojson(root / "ground_truth.geojson")
    assert set(truth["traffic_sign"]) == {"NL:G11", "NL:J24", "NL:OB54"}
    plated = truth.loc[truth["traffic_sign"] == "NL:OB54", "post_traffic_sign"]
    assert (plated == "NL:G11,OB54").all()  # a plate hangs only where its `under` allows
    boxes = pd.read_csv(root / "truth_detections.csv")
    assert set(boxes["class"]) <= {"NL:G11", "NL:J24", "NL:OB54"} and len(boxes) > 0
    assert json.loads((root / "simulation.json").read_text())["catalogue"] == str(catalogue)
    # the faces as painted: the template's green inside the triangle's boxes, the generic blue in the disc's
    for code, channel in (("NL:J24", 1), ("NL:G11", 0)):
        rows = boxes[(boxes["class"] == code) & (boxes.x2 - boxes.x1 > 25)]
        assert len(rows), code
        row = rows.iloc[0]
        img = cv2.imread(str(root / "images" / row.file))
        cx, cy = round((row.x1 + row.x2) / 2), round(row.y1 + 0.65 * (row.y2 - row.y1))
        b, g, r = img[cy - 1 : cy + 2, cx - 1 : cx + 2].reshape(-1, 3).mean(axis=0)
        assert [b, g, r][channel] > 1.4 * max(v for i, v in enumerate([b, g, r]) if i != channel), code


def test_cli_simulates_with_a_catalogue(tmp_path: Path) -> None:
    catalogue = _nl_catalogue(tmp_path / "nl")
    out = tmp_path / "tour"
    args = ["simulate", "-o", str(out), "--frames", "30", "--no-images", "--catalogue", str(catalogue)]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert set(read_geojson(out / "ground_truth.geojson")["traffic_sign"]) <= {"NL:G11", "NL:J24", "NL:OB54"}


def test_the_built_in_catalogue_is_not_named_in_simulation_json(tmp_path: Path) -> None:
    root = simulate_tour(tmp_path / "t", SimulationConfig(n_frames=2, render=False)).out_dir
    assert "catalogue" not in json.loads((root / "simulation.json").read_text())


# --- street photos behind the posts ---------------------------------------------------------------


def _photos(
    folder: Path, colours: list[tuple[int, int, int]], size: tuple[int, int] = (400, 200)
) -> list[Path]:
    """Plain photos of one BGR colour each (another aspect than the frame's: cut, then resized)."""
    folder.mkdir()
    paths = []
    for k, colour in enumerate(colours):
        path = folder / f"street_{k}.png"
        cv2.imwrite(str(path), np.full((size[1], size[0], 3), colour, np.uint8))
        paths.append(path)
    return paths


def test_backdrops_replace_the_drawn_scenery_and_keep_the_truth(tmp_path: Path) -> None:
    colours = [(20, 200, 20), (200, 20, 200)]
    photos = _photos(tmp_path / "photos", colours)
    drawn = simulate_tour(tmp_path / "drawn", SMALL).out_dir
    street = simulate_tour(tmp_path / "street", dataclasses.replace(SMALL, backdrops=tuple(photos))).out_dir
    for name in ("gps.csv", "truth_detections.csv", "truth_track.csv", "ground_truth.geojson"):
        assert (drawn / name).read_bytes() == (street / name).read_bytes()
    corners = []
    for k in range(SMALL.n_frames):
        img = cv2.imread(str(street / "images" / f"frame_{k:05d}.jpg"))
        assert img.shape == (SMALL.image_height_px, SMALL.image_width_px, 3)
        corners.append(img[:8, :8].reshape(-1, 3).mean(axis=0))  # no sign in the top-left corner
    nearest = [int(np.argmin([np.abs(c - col).sum() for col in colours])) for c in corners]
    assert all(np.abs(c - colours[i]).max() < 25 for c, i in zip(corners, nearest, strict=True))
    assert set(nearest) == {0, 1}  # both photos are used
    # the signs are still drawn on them: the true boxes differ from the plain photo
    boxes = pd.read_csv(street / "truth_detections.csv")
    big = boxes.assign(w=boxes.x2 - boxes.x1).sort_values("w").iloc[-1]
    img = cv2.imread(str(street / "images" / big["file"])).astype(float)
    inside = img[int(big.y1) + 2 : int(big.y2) - 2, int(big.x1) + 2 : int(big.x2) - 2].reshape(-1, 3)
    assert min(np.abs(inside - col).sum(axis=1).mean() for col in colours) > 60
    record = json.loads((street / "simulation.json").read_text())
    assert record["backdrops"] == [str(p) for p in photos]


def test_an_unreadable_backdrop_is_a_clear_error_and_writes_nothing(tmp_path: Path) -> None:
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"not a jpeg")
    with pytest.raises(GeosignsError, match=r"cannot read the backdrop photo .*broken\.jpg"):
        simulate_tour(tmp_path / "t", dataclasses.replace(SMALL, backdrops=(bad,)))
    assert not (tmp_path / "t").exists()


def test_cli_takes_a_folder_of_backdrops(tmp_path: Path) -> None:
    _photos(tmp_path / "photos", [(90, 90, 200)])
    (tmp_path / "photos" / "notes.txt").write_text("not a photo")
    args = ["simulate", "-o", str(tmp_path / "t"), "--frames", "3", "--image-size", "96x54"]
    result = CliRunner().invoke(cli, [*args, "--backdrops", str(tmp_path / "photos")])
    assert result.exit_code == 0, result.output
    record = json.loads((tmp_path / "t" / "simulation.json").read_text())
    assert [Path(p).name for p in record["backdrops"]] == ["street_0.png"]
    (tmp_path / "empty").mkdir()
    result = CliRunner().invoke(cli, [*args, "--force", "--backdrops", str(tmp_path / "empty")])
    assert result.exit_code == 2 and "holds no .jpg or .png photo" in result.output


def test_a_tour_whose_every_fix_is_in_a_burst_says_so_instead_of_an_rms(tmp_path: Path) -> None:
    args = ["simulate", "-o", str(tmp_path / "t"), "--frames", "3", "--image-size", "64x48", "--no-images"]
    result = CliRunner().invoke(cli, [*args, "--gps-burst-rate", "1"])
    assert result.exit_code == 0 and "GPS RMS error n/a (every fix an outlier)" in result.output
    assert "RuntimeWarning" not in result.output
