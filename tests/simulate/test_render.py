"""The pinhole camera: true boxes against the paper's formulas, rendered faces inside their boxes."""

from __future__ import annotations

import numpy as np
import pytest

from geosigns.catalogue import load_catalogue
from geosigns.simulate import SimulationConfig
from geosigns.simulate.render import fit_backdrop, render_frame, truth_boxes
from geosigns.simulate.scene import Scene, SignPost, build_panels

CATALOGUE = load_catalogue()
CFG = SimulationConfig(hfov_deg=60.0, image_width_px=960, image_height_px=540, camera_height_m=1.1)
CAMERA = CFG.camera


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


@pytest.mark.parametrize("wide", [True, False])
def test_backdrop_is_cut_about_its_centre_to_the_frames_aspect(wide: bool) -> None:
    thirds = np.zeros((90, 270, 3), np.uint8)
    thirds[:, :90], thirds[:, 90:180], thirds[:, 180:] = (255, 0, 0), (0, 255, 0), (0, 0, 255)
    photo = thirds if wide else np.ascontiguousarray(thirds.transpose(1, 0, 2))
    camera = SimulationConfig(image_width_px=64, image_height_px=64).camera
    fitted = fit_backdrop(photo, camera)
    assert fitted.shape == (64, 64, 3)
    assert (fitted[2:-2, 2:-2] == (0, 255, 0)).all()  # the middle third only


@pytest.mark.parametrize("pitch_deg", [0.0, -5.0])
def test_a_post_is_painted_behind_its_own_plate(pitch_deg: float) -> None:
    """A main sign and its plate hang at one depth: drawn panel by panel, the main sign's pole had
    been painted down through the plate (every plate with the camera tilted down)."""
    cfg = SimulationConfig(
        hfov_deg=60.0,
        image_width_px=960,
        image_height_px=540,
        camera_height_m=1.1,
        camera_pitch_deg=pitch_deg,
    )
    camera = cfg.camera
    post = SignPost(0, 0.0, 8.0, 180.0, ("DE:241-31", "DE:1000-32"))
    panels = build_panels([post], CATALOGUE, cfg, np.random.default_rng(0))
    plate = next(p for p in panels if p.sign.code == "DE:1000-32")
    (box,) = [b for p, b in truth_boxes(camera, (0.0, 0.0, 0.0), panels, cfg) if p is plate]
    drawn = render_frame(
        camera, (0.0, 0.0, 0.0), Scene(panels, [], np.empty((0, 2, 2))), np.random.default_rng(0)
    )
    x1, y1, x2, y2 = box
    cx = (x1 + x2) / 2
    # the pole's column through the plate's upper white band: white, not the pole's grey (115)
    band = drawn[round(y1 + 0.1 * (y2 - y1)) : round(y1 + 0.25 * (y2 - y1)), round(cx) - 1 : round(cx) + 2]
    assert band.mean() > 180, band.mean()
