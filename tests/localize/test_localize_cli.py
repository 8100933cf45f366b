import json
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from geosigns.catalogue import load_catalogue
from geosigns.cli import cli
from geosigns.config import LocalizeConfig
from geosigns.ingest import load_tour
from geosigns.localize import localize
from geosigns.localize.project import geodesic_distance_m
from geosigns.simulate import SimulationConfig, simulate_tour


@pytest.fixture(scope="module")
def tour_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "tour"
    simulate_tour(out, SimulationConfig(seed=3, n_frames=80, render=False))
    return out


def _run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_localize_writes_rfc7946_signs_and_observations(tour_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    code, stdout, _ = _run(
        "localize", str(tour_dir), "--detections", str(tour_dir / "truth_detections.csv"), "-o", str(out)
    )
    assert code == 0, stdout
    signs = json.loads((out / "signs.geojson").read_text())
    assert signs["type"] == "FeatureCollection" and "crs" not in signs and signs["features"]
    props = signs["features"][0]["properties"]
    assert {"traffic_sign", "direction", "accuracy_m", "score", "n_observations"} <= set(props)
    assert signs["features"][0]["geometry"]["type"] == "Point"
    obs = json.loads((out / "observations.geojson").read_text())
    assert {"traffic_sign", "distance_m", "bearing_deg", "file", "score", "sign_id"} <= set(
        obs["features"][0]["properties"]
    )
    assert f"{len(signs['features'])} signs" in stdout
    assert {"frames.csv", "detections.csv", "reports"} <= {p.name for p in out.iterdir()}
    # the same inputs again: reused; other detections: refused, then redone with --force
    code, stdout, _ = _run(
        "localize", str(tour_dir), "--detections", str(tour_dir / "truth_detections.csv"), "-o", str(out)
    )
    assert code == 0 and "(reused)" in stdout
    fewer = tmp_path / "fewer.csv"
    pd.read_csv(tour_dir / "truth_detections.csv").iloc[:-3].to_csv(fewer, index=False)
    code, _, stderr = _run("localize", str(tour_dir), "--detections", str(fewer), "-o", str(out))
    assert code == 1 and "--force" in stderr and "Traceback" not in stderr
    code, stdout, _ = _run("localize", str(tour_dir), "--detections", str(fewer), "-o", str(out), "--force")
    assert code == 0 and "(reused)" not in stdout


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda df: df.drop(columns=["score"]), "lacks column(s) score"),
        (lambda df: df.assign(**{"class": "DE:9999"}), "DE:9999"),
        (lambda df: df.assign(x2="wide"), "must be finite numbers"),
        (lambda df: df.assign(x2="inf"), "must be finite numbers"),
        (lambda df: df.assign(**{"class": ""}), "line 2: the class is empty"),
    ],
)
def test_bad_detections_fail_cleanly_and_write_nothing(tour_dir: Path, tmp_path: Path, edit, message) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.csv"
    edit(pd.read_csv(tour_dir / "truth_detections.csv")).to_csv(bad, index=False)
    code, _, stderr = _run("localize", str(tour_dir), "--detections", str(bad), "-o", str(tmp_path / "out"))
    assert code == 1 and message in stderr and "Traceback" not in stderr
    assert not (tmp_path / "out").exists()  # checked before anything is written


def test_detections_of_files_not_in_the_tour_are_reported_and_skipped(tour_dir: Path, tmp_path: Path) -> None:
    dets = pd.read_csv(tour_dir / "truth_detections.csv")
    extra = dets.iloc[:2].assign(file="not_here.jpg")
    path = tmp_path / "dets.csv"
    pd.concat([dets, extra]).to_csv(path, index=False)
    code, _, stderr = _run("localize", str(tour_dir), "--detections", str(path), "-o", str(tmp_path / "out"))
    assert code == 0
    assert "skipped 2 detection(s)" in stderr and "not_here.jpg" in stderr


def test_detections_as_geosigns_detect_prints_them_name_the_frames_by_path(
    tour_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`geosigns detect TOUR/images/*.jpg` prints the paths it was given: they had all been skipped as
    files not in the tour (exit 0, no sign); a CSV of no frame of the tour is an error saying why."""
    dets = pd.read_csv(tour_dir / "truth_detections.csv")
    expected = tmp_path / "plain"
    assert (
        _run(
            "localize",
            str(tour_dir),
            "--detections",
            str(tour_dir / "truth_detections.csv"),
            "-o",
            str(expected),
        )[0]
        == 0
    )
    monkeypatch.chdir(tour_dir.parent)
    for name, files in (("absolute", tour_dir / "images"), ("relative", Path(tour_dir.name) / "images")):
        path = tmp_path / f"{name}.csv"
        dets.assign(file=[str(files / f) for f in dets["file"]]).to_csv(path, index=False)
        code, _, stderr = _run(
            "localize", str(tour_dir), "--detections", str(path), "-o", str(tmp_path / name)
        )
        assert code == 0 and "skipped" not in stderr, stderr
        pd.testing.assert_frame_equal(
            gpd.read_file(tmp_path / name / "signs.geojson"), gpd.read_file(expected / "signs.geojson")
        )
    other = tmp_path / "other.csv"
    dets.assign(file=[f"/elsewhere/images/{f}" for f in dets["file"]]).to_csv(other, index=False)
    code, _, stderr = _run("localize", str(tour_dir), "--detections", str(other), "-o", str(tmp_path / "o"))
    assert code == 1 and f"none of the {len(dets)} detections in {other} is of a frame of this tour" in stderr
    assert "relative to" in stderr and stderr.count("\n") == 1 and not (tmp_path / "o").exists()


def test_detection_column_names_match_case_insensitively(tour_dir: Path, tmp_path: Path) -> None:
    dets = pd.read_csv(tour_dir / "truth_detections.csv")
    path = tmp_path / "dets.csv"
    dets.rename(columns=str.upper).to_csv(path, index=False)
    code, _, stderr = _run("localize", str(tour_dir), "--detections", str(path), "-o", str(tmp_path / "out"))
    assert code == 0, stderr
    assert len(gpd.read_file(tmp_path / "out" / "signs.geojson")) > 0


def test_boxes_outside_the_frame_are_reported_and_skipped(tour_dir: Path, tmp_path: Path) -> None:
    dets = pd.read_csv(tour_dir / "truth_detections.csv")
    huge = dets.iloc[:3].assign(x1=0.0, y1=0.0, x2=1e300, y2=1e300)  # once: "outside of bounds" in the fit
    path = tmp_path / "dets.csv"
    pd.concat([dets, huge]).to_csv(path, index=False)
    code, _, stderr = _run("localize", str(tour_dir), "--detections", str(path), "-o", str(tmp_path / "out"))
    assert code == 0 and "Traceback" not in stderr
    assert "skipped 3 detection(s) whose box lies outside the" in stderr


def test_localize_maps_a_simulated_tour_near_its_truth(tour_dir: Path) -> None:
    catalogue = load_catalogue()
    detections = pd.read_csv(tour_dir / "truth_detections.csv")
    obs, signs = localize(load_tour(tour_dir), detections, catalogue, LocalizeConfig(gps_filter=False))
    truth = gpd.read_file(tour_dir / "ground_truth.geojson")
    mains = truth.loc[truth["kind"] == "main"]
    # a mapped sign carries its post's codes (main and plates), as the truth's post_traffic_sign does
    assert set(signs["traffic_sign"]) <= set(mains["post_traffic_sign"])  # no class the tour lacks
    assert len(mains) - 1 <= len(signs) <= len(mains) + 1  # at most one unseen at the ends, or one split
    errors = []
    for t in mains.itertuples():
        same = signs.loc[signs["traffic_sign"] == t.post_traffic_sign]
        if len(same):  # each true sign against the nearest mapped sign of its own class
            y, x = same.geometry.y, same.geometry.x
            errors.append(geodesic_distance_m(t.geometry.y, t.geometry.x, y, x).min())
    assert len(errors) >= len(mains) - 1
    assert np.median(errors) < 5.0  # GPS is 3 m RMS; the single view alone is far worse at p90
    assert max(errors) < 10.0  # the neighbouring sign of another class stands >= 30 m away
    for m in signs.itertuples():  # and no mapped sign is a mislabelled or spurious one
        same = mains.loc[mains["post_traffic_sign"] == m.traffic_sign]
        assert geodesic_distance_m(m.geometry.y, m.geometry.x, same.geometry.y, same.geometry.x).min() < 10.0
    assert set(obs["sign_id"]) == set(signs["sign_id"])
