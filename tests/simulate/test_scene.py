"""The world beside the route: posts from the catalogue, plates where they fit, Mapillary positions."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from geosigns.catalogue import load_catalogue
from geosigns.geometry import LocalFrame
from geosigns.simulate import SimulationConfig
from geosigns.simulate.render import truth_boxes
from geosigns.simulate.scene import SignPost, build_panels, mapillary_posts
from geosigns.simulate.trajectory import Trajectory

CATALOGUE = load_catalogue()
CFG = SimulationConfig(hfov_deg=60.0, image_width_px=960, image_height_px=540, camera_height_m=1.1)
CAMERA = CFG.camera
ORIGIN = LocalFrame(52.5, 13.4)


def test_plate_hangs_under_its_main_sign_and_joins_the_osm_value() -> None:
    post = SignPost(0, 0.0, 12.0, 180.0, ("DE:239", "DE:1022-10"))
    assert post.traffic_sign == "DE:239,1022-10"
    panels = build_panels([post], CATALOGUE, CFG, np.random.default_rng(0))
    boxes = dict((p.sign.code, box) for p, box in truth_boxes(CAMERA, (0.0, 0.0, 0.0), panels, CFG))
    main, plate = boxes["DE:239"], boxes["DE:1022-10"]
    assert main[3] < plate[1]  # the plate's top is below the main sign's bottom
    assert plate[1] - main[3] == pytest.approx(CAMERA.focal_px * 0.05 / 12.0, rel=0.05)
    assert plate[3] - plate[1] == pytest.approx(0.75 * (main[3] - main[1]), rel=0.02)


def test_mapillary_signs_beside_the_route_are_used(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    traj = Trajectory(ORIGIN, np.arange(0, 60.0, 0.1), np.arange(0, 60.0, 0.1) * 5.0, np.zeros(600))
    lon, lat = ORIGIN.to_lonlat(np.array([50.0, 100.0, 150.0, 200.0]), np.array([4.0, -3.0, 40.0, 0.2]))
    features = [
        {"type": "Feature", "properties": {"VZ": vz}, "geometry": {"type": "Point", "coordinates": [x, y]}}
        for vz, x, y in zip([237, 241, 240, 240], lon, lat, strict=True)
    ]
    layout = tmp_path / "signs.geojson"
    layout.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    posts = mapillary_posts(
        traj, (0.0, 59.0), layout, CATALOGUE, SimulationConfig(), np.random.default_rng(0)
    )
    assert len(posts) == 2  # 40 m off the route and on the path itself: dropped
    assert posts[0].codes == ("DE:237",)
    assert posts[1].codes[0] in ("DE:241-30", "DE:241-31")
    assert all(abs((p.facing_deg - 270 + 180) % 360 - 180) < 25 for p in posts)  # riding east: faces west
    # a hand-made layout's lines, empty geometries and sign numbers that are no numbers had been internal
    # errors: left out, and said
    x, y = ORIGIN.to_lonlat(np.array([50.0, 60.0]), np.array([4.0, 4.0]))
    features += [
        {
            "type": "Feature",
            "properties": {"VZ": 240},
            "geometry": {"type": "LineString", "coordinates": [[x[0], y[0]], [x[1], y[1]]]},
        },
        {"type": "Feature", "properties": {"VZ": 240}, "geometry": None},
        {
            "type": "Feature",
            "properties": {"VZ": "abc"},
            "geometry": {"type": "Point", "coordinates": [x[1], y[1]]},
        },
        {
            "type": "Feature",
            "properties": {"VZ": None},
            "geometry": {"type": "Point", "coordinates": [x[1], y[1]]},
        },
    ]
    layout.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    with caplog.at_level(logging.WARNING):
        again = mapillary_posts(
            traj, (0.0, 59.0), layout, CATALOGUE, SimulationConfig(), np.random.default_rng(0)
        )
    assert [p.codes[0][:6] for p in again] == [p.codes[0][:6] for p in posts]
    assert "left out 4 features that are no point or whose VZ is no sign number" in caplog.text
