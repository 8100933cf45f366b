"""Simulated tours with known truth: measure localization without hand-labelled rides.

A tour is a ground-truth trajectory (synthetic, or a smoothed real SimRa ride), sign posts beside it
(placed along the route, or the real Mapillary layout near a ride), a level pinhole camera looking
along the direction of travel at 1 fps, and phone-like sensor series derived from the same motion:

* GPS at 1 Hz with Gauss–Markov (first-order autoregressive) error per axis — time-correlated like a
  phone's, so that all sightings of one sign share most of the error, as on a real ride — whose size
  drifts slowly; the reported ``accuracy_m`` follows that drift (the 68 % radius of the current
  error distribution, with jitter), and ~1.5 % of the fixes jump 10–30 m without the accuracy saying so.
* accelerometer (gravity + motion + vibration + bumps), gyroscope (yaw rate + noise) and
  magnetometer (Earth's field in Berlin, declination ignored) at 10 Hz in the phone's axes: portrait on
  the handlebar, screen toward the rider, so x = right, y = up, z = backward.

Written in the canonical tour format (docs/tour-format.md), plus the truth: ``ground_truth.geojson``
(one point per sign panel: ``traffic_sign``, ``direction`` = compass direction the face looks,
``sign_id``, ``post_id``, ``post_traffic_sign`` as OSM writes a post, e.g. ``DE:239,1022-10``),
``truth_detections.csv`` (the exact boxes in the detect CSV format, score 1, plus the ``sign_id``
they show), ``truth_track.csv`` (the
true camera pose per frame) and ``simulation.json`` (the configuration).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import cv2
import geopandas as gpd
import numpy as np
import pandas as pd
from scipy.signal import lfilter
from scipy.spatial import cKDTree

from geosigns import __version__
from geosigns.atomic import atomic_folder
from geosigns.catalogue import Catalogue, SignClass, join_codes, load_catalogue
from geosigns.errors import DatasetError, GeosignsError, OutputExistsError
from geosigns.export.geojson import write_geojson
from geosigns.geometry import LocalFrame, angle_diff_deg, focal_length_px
from geosigns.records import CRS, DETECTION_COLUMNS
from geosigns.simulate.drawings import draw_sign, draw_sign_back, drawable_codes
from geosigns.simulate.trajectory import Trajectory, ride_trajectory, synthetic_trajectory

log = logging.getLogger(__name__)

GRAVITY_MPS2 = 9.81
EARTH_FIELD_UT = (18.5, 46.0)  # horizontal (to magnetic north), vertical (down) in Berlin
NEAR_M = 0.5
ROAD_NEAR_M = 2.0  # the ground under the first ~3 m is below the image anyway
PANEL_GAP_M = 0.05
TIME_ZONE = timezone(timedelta(hours=2))  # written times carry a Berlin summer offset
PLATES_FOR = {  # which plate may hang under which main sign
    "DE:1022-10": ("DE:239", "DE:242.1", "DE:267"),
    "DE:1000-32": ("DE:237", "DE:240", "DE:241-30", "DE:241-31"),
}
MAPILLARY_CODES = {237: ("DE:237",), 240: ("DE:240",), 241: ("DE:241-30", "DE:241-31")}


@dataclass(frozen=True)
class SimulationConfig:
    """Everything that shapes a simulated tour; the same config and seed give the same tour."""

    seed: int = 0
    noise_seed: int | None = None  # set: another pass over the same route and signs, with fresh sensor noise
    n_frames: int = 60
    frame_interval_s: float = 1.0
    start_time_s: float = 1780308000.0  # 2026-06-01 10:00 UTC
    # trajectory: synthetic around the origin, or a real SimRa ride from ride_start_s on
    ride: Path | None = None
    ride_start_s: float = 0.0
    origin_lat: float = 52.5125
    origin_lon: float = 13.3500
    cruise_speed_mps: float = 5.0
    # signs: placed along the route, or the Mapillary layout (GeoJSON with VZ) near the route
    mapillary: Path | None = None
    sign_spacing_m: float = 45.0
    plate_probability: float = 0.35
    left_side_probability: float = 0.2
    sign_offset_m: tuple[float, float] = (2.0, 6.0)
    max_mapillary_offset_m: float = 12.0
    facing_jitter_deg: float = 8.0
    sign_bottom_m: float = 2.0  # lower edge of the lowest panel above the ground
    # camera
    hfov_deg: float = 60.0
    image_width_px: int = 960
    image_height_px: int = 540
    camera_height_m: float = 1.1
    max_distance_m: float = 40.0
    min_box_px: float = 10.0
    max_view_angle_deg: float = 75.0  # between the sign's face normal and the ray to the camera
    # GPS (sigma is the horizontal RMS error, i.e. sigma/sqrt(2) per axis)
    gps_sigma_m: float = 3.0
    gps_tau_s: float = 30.0
    gps_interval_s: float = 1.0
    gps_outlier_rate: float = 0.015
    gps_outlier_m: tuple[float, float] = (10.0, 30.0)
    gps_speed_sigma_mps: float = 0.3
    # inertial sensors
    imu_rate_hz: float = 10.0
    # output
    render: bool = True  # False: 1x1 placeholder JPEGs (fast benchmarks; truth and sensors unchanged)
    jpeg_quality: int = 85

    def __post_init__(self) -> None:
        problems = []
        if self.n_frames < 1:
            problems.append("n_frames must be at least 1")
        if not 1.0 <= self.hfov_deg <= 170.0:
            problems.append("hfov_deg must be between 1 and 170")
        if self.image_width_px < 16 or self.image_height_px < 16:
            problems.append("the image must be at least 16x16 px")
        for name in ("frame_interval_s", "gps_interval_s", "gps_tau_s", "imu_rate_hz", "cruise_speed_mps"):
            if getattr(self, name) <= 0:
                problems.append(f"{name} must be positive")
        if self.gps_sigma_m < 0:
            problems.append("gps_sigma_m must not be negative")
        if not 0 <= self.gps_outlier_rate <= 1:
            problems.append("gps_outlier_rate must be between 0 and 1")
        if not 1 <= self.jpeg_quality <= 100:
            problems.append("jpeg_quality must be between 1 and 100")
        if problems:
            raise GeosignsError("simulation settings: " + "; ".join(problems))

    @property
    def camera(self) -> PinholeCamera:
        return PinholeCamera(self.hfov_deg, self.image_width_px, self.image_height_px, self.camera_height_m)


@dataclass(frozen=True)
class SimulationResult:
    out_dir: Path
    n_frames: int
    n_posts: int
    n_signs: int
    n_truth_boxes: int
    gps_rms_error_m: float  # of the fixes that are not outliers
    n_gps_outliers: int
    rendered: bool


@dataclass(frozen=True)
class PinholeCamera:
    """A level rectilinear camera; pixel coordinates are continuous (pixel i spans [i, i+1))."""

    hfov_deg: float
    width_px: int
    height_px: int
    height_m: float = 1.1

    @property
    def focal_px(self) -> float:
        return focal_length_px(self.hfov_deg, self.width_px)

    def project(
        self, points_enu_m: np.ndarray, east_m: float, north_m: float, heading_deg: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) and depths along the optical axis (N,) of world points (N, 3)."""
        h = np.radians(heading_deg)
        d = np.asarray(points_enu_m, float) - np.array([east_m, north_m, self.height_m])
        x = d[:, 0] * np.cos(h) - d[:, 1] * np.sin(h)
        z = d[:, 0] * np.sin(h) + d[:, 1] * np.cos(h)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.width_px / 2 + self.focal_px * x / z
            v = self.height_px / 2 - self.focal_px * d[:, 2] / z
        return np.column_stack([u, v]), z


@dataclass(frozen=True)
class SignPost:
    post_id: int
    east_m: float
    north_m: float
    facing_deg: float  # compass direction the faces look (toward the approaching rider)
    codes: tuple[str, ...]  # top to bottom: the main sign, then its plates

    @property
    def traffic_sign(self) -> str:
        """The OSM value of the post: ``DE:239,1022-10``."""
        return join_codes(self.codes)


@dataclass(frozen=True, eq=False)
class Panel:
    """One sign face in the world: its class, post, centre and outline (N, 3) in local metres."""

    sign_id: int
    post: SignPost
    sign: SignClass
    centre_enu_m: np.ndarray
    corners_enu_m: np.ndarray  # top-left, top-right, bottom-right, bottom-left as seen from the front
    outline_enu_m: np.ndarray
    texture: np.ndarray
    back: np.ndarray


@dataclass(frozen=True, eq=False)
class Facade:
    start_enu_m: np.ndarray  # ground points (2,), the wall runs from start to end
    end_enu_m: np.ndarray
    height_m: float
    texture: np.ndarray


@dataclass(frozen=True, eq=False)
class Scene:
    """What the camera can see besides sky and ground."""

    panels: list[Panel]
    facades: list[Facade]
    road: np.ndarray  # (N, 2, 2) left/right edge points along the route, local metres


# --- scene --------------------------------------------------------------------------------------


def build_panels(
    posts: list[SignPost], catalogue: Catalogue, cfg: SimulationConfig, rng: np.random.Generator
) -> list[Panel]:
    """The sign faces of ``posts`` in 3-D, main sign on top, each a little faded (shade 0.8–1.05)."""
    panels: list[Panel] = []
    for post in posts:
        signs = [catalogue[c] for c in post.codes]
        f = np.radians(post.facing_deg)
        # the viewer looks along -facing; their right hand points this way:
        across = np.array([-np.cos(f), np.sin(f), 0.0])
        up = np.array([0.0, 0.0, 1.0])
        top = cfg.sign_bottom_m + sum(s.height_mm / 1000 for s in signs) + PANEL_GAP_M * (len(signs) - 1)
        shade = rng.uniform(0.8, 1.05)
        for sign in signs:
            w, h = sign.width_mm / 1000, sign.height_mm / 1000
            centre = np.array([post.east_m, post.north_m, top - h / 2])
            top -= h + PANEL_GAP_M
            corners = np.array(
                [
                    centre - across * w / 2 + up * h / 2,
                    centre + across * w / 2 + up * h / 2,
                    centre + across * w / 2 - up * h / 2,
                    centre - across * w / 2 - up * h / 2,
                ]
            )
            if sign.shape == "round":
                a = np.linspace(0, 2 * np.pi, 72, endpoint=False)
                outline = centre + np.outer(np.cos(a) * w / 2, across) + np.outer(np.sin(a) * h / 2, up)
            else:
                outline = corners
            face = draw_sign(sign).copy()
            face[..., :3] = np.clip(face[..., :3] * shade, 0, 255).astype(np.uint8)
            panels.append(
                Panel(len(panels), post, sign, centre, corners, outline, face, draw_sign_back(sign))
            )
    return panels


def _main_and_plates(catalogue: Catalogue) -> tuple[list[str], list[str]]:
    drawable = set(drawable_codes())
    main = [s.code for s in catalogue.signs if s.kind == "main" and s.code in drawable]
    plates = [s.code for s in catalogue.signs if s.kind == "plate" and s.code in drawable]
    if not main:
        raise GeosignsError("the sign catalogue has no main sign the simulator can draw")
    return main, plates


def place_signs_along(
    traj: Trajectory,
    t_span_s: tuple[float, float],
    catalogue: Catalogue,
    cfg: SimulationConfig,
    rng: np.random.Generator,
) -> list[SignPost]:
    """Posts every ~sign_spacing_m on the seen part of the route, classes cycling so that all appear."""
    main, plates = _main_and_plates(catalogue)
    d_lo, d_hi = np.interp(t_span_s, traj.time_s, traj.distance_samples_m)
    order = list(rng.permutation(main))
    posts: list[SignPost] = []
    d = d_lo + rng.uniform(15.0, 25.0)
    while d < d_hi - 3.0:
        t = float(traj.time_at_distance(np.array(d)))
        (e,), (n,) = traj.position(np.array([t]))
        h = float(traj.heading_deg(np.array(t)))
        side = -1.0 if rng.random() < cfg.left_side_probability else 1.0
        offset = rng.uniform(*cfg.sign_offset_m)
        e += side * offset * np.cos(np.radians(h))
        n -= side * offset * np.sin(np.radians(h))
        code = order[len(posts) % len(order)]
        codes = [code]
        fitting = [p for p in plates if code in PLATES_FOR.get(p, ())]
        if fitting and rng.random() < cfg.plate_probability:
            codes.append(str(rng.choice(fitting)))
        facing = (h + 180.0 + _jitter(rng, cfg.facing_jitter_deg)) % 360.0
        posts.append(SignPost(len(posts), float(e), float(n), float(facing), tuple(codes)))
        d += cfg.sign_spacing_m * rng.uniform(0.7, 1.3)
    return posts


def mapillary_posts(
    traj: Trajectory,
    t_span_s: tuple[float, float],
    path: Path,
    cfg: SimulationConfig,
    rng: np.random.Generator,
) -> list[SignPost]:
    """The real signs of a Mapillary layout (``VZ`` 237/240/241) beside the ridden part of the route."""
    try:
        layout = gpd.read_file(path, engine="pyogrio")
    except Exception as exc:  # pyogrio raises several unrelated types for unreadable files
        raise DatasetError(f"cannot read the sign layout {path}: {exc}") from exc
    if "VZ" not in layout.columns:
        raise DatasetError(f"{path}: no 'VZ' property; expected the Mapillary layout of signs 237/240/241")
    keep = (traj.time_s >= t_span_s[0]) & (traj.time_s <= t_span_s[1])
    route = np.column_stack([traj.east_m[keep], traj.north_m[keep]])
    headings = traj.heading_samples_rad[keep]
    east, north = traj.frame.to_local(layout.geometry.x.to_numpy(), layout.geometry.y.to_numpy())
    dist, idx = cKDTree(route).query(np.column_stack([east, north]))
    posts: list[SignPost] = []
    for i in np.flatnonzero((dist <= cfg.max_mapillary_offset_m) & (dist >= 1.0)):
        codes = MAPILLARY_CODES.get(int(layout["VZ"].iloc[i]))
        if codes is None:
            continue
        facing = (np.degrees(headings[idx[i]]) + 180.0 + _jitter(rng, cfg.facing_jitter_deg)) % 360.0
        posts.append(
            SignPost(len(posts), float(east[i]), float(north[i]), float(facing), (str(rng.choice(codes)),))
        )
    return posts


def _jitter(rng: np.random.Generator, sigma: float) -> float:
    return float(np.clip(rng.normal(0.0, sigma), -2.5 * sigma, 2.5 * sigma))


def _facades(traj: Trajectory, rng: np.random.Generator) -> list[Facade]:
    """Building fronts 9–16 m either side of the route: clutter and parallax for the detector."""
    facades: list[Facade] = []
    for side in (-1.0, 1.0):
        d = rng.uniform(0.0, 15.0)
        while d < traj.distance_samples_m[-1]:
            length = rng.uniform(10.0, 22.0)
            t0, t1 = traj.time_at_distance(np.array([d, d + length]))
            h = np.radians(traj.heading_deg(np.array([t0, t1])))
            straight = angle_diff_deg(np.degrees(h[1] - h[0]), 0.0) < 15.0  # none across a turn
            if straight and rng.random() < 0.75:
                e, n = traj.position(np.array([t0, t1]))
                offset = rng.uniform(9.0, 16.0)
                start = np.array([e[0] + side * offset * np.cos(h[0]), n[0] - side * offset * np.sin(h[0])])
                end = np.array([e[1] + side * offset * np.cos(h[1]), n[1] - side * offset * np.sin(h[1])])
                height = rng.uniform(6.0, 18.0)
                facades.append(Facade(start, end, height, _facade_texture(rng, length, height)))
            d += length + rng.uniform(1.0, 8.0)
    return facades


def _facade_texture(rng: np.random.Generator, length_m: float, height_m: float) -> np.ndarray:
    px_per_m = 8
    w, h = max(4, round(length_m * px_per_m)), max(4, round(height_m * px_per_m))
    wall = np.clip(rng.uniform(110, 200) + rng.normal(0.0, 12.0, 3), 0, 255)  # greys and beiges
    tex = np.empty((h, w, 4), np.uint8)
    tex[..., :3] = wall
    tex[..., 3] = 255
    glass = (wall * rng.uniform(0.35, 0.6)).astype(int).tolist()
    for y in range(px_per_m, h - 2 * px_per_m, 3 * px_per_m):
        for x in range(px_per_m, w - px_per_m, 2 * px_per_m):
            cv2.rectangle(tex, (x, y), (x + px_per_m - 2, y + 2 * px_per_m - 4), (*glass, 255), -1)
    noise = rng.normal(0.0, 6.0, (h, w, 1))
    tex[..., :3] = np.clip(tex[..., :3] + noise, 0, 255).astype(np.uint8)
    return tex


# --- rendering ----------------------------------------------------------------------------------


def _paste(canvas: np.ndarray, texture: np.ndarray, corners_px: np.ndarray) -> None:
    """Warp a BGRA texture onto the quad ``corners_px`` (TL, TR, BR, BL) and alpha-blend it."""
    hh, ww = canvas.shape[:2]
    x0, y0 = np.floor(corners_px.min(axis=0)).astype(int)
    x1, y1 = np.ceil(corners_px.max(axis=0)).astype(int)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, ww), min(y1, hh)
    if x1 <= x0 or y1 <= y0:
        return
    th, tw = texture.shape[:2]
    on_screen = max(
        np.linalg.norm(corners_px[1] - corners_px[0]), np.linalg.norm(corners_px[3] - corners_px[0])
    )
    k = on_screen / max(tw, th)
    if k < 1.0:  # shrink first: a plain warp of a much larger texture aliases
        tw, th = max(2, round(tw * k)), max(2, round(th * k))
        texture = cv2.resize(texture, (tw, th), interpolation=cv2.INTER_AREA)
    src = np.array([[0, 0], [tw, 0], [tw, th], [0, th]], np.float32) - 0.5
    dst = (corners_px - [x0, y0] - 0.5).astype(np.float32)
    warped = cv2.warpPerspective(
        texture,
        cv2.getPerspectiveTransform(src, dst),
        (x1 - x0, y1 - y0),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0, 0, 0, 0),
    )
    alpha = warped[..., 3:4].astype(np.float32) / 255.0
    roi = canvas[y0:y1, x0:x1]
    roi[:] = (roi * (1.0 - alpha) + warped[..., :3] * alpha).astype(np.uint8)


@functools.lru_cache(maxsize=4)
def _sky_and_ground(camera: PinholeCamera) -> np.ndarray:
    w, h = camera.width_px, camera.height_px
    horizon = h // 2
    img = np.empty((h, w, 3), np.uint8)
    top, low = np.array([215, 170, 120.0]), np.array([240, 228, 215.0])
    mix = np.linspace(0.0, 1.0, horizon)[:, None]
    img[:horizon] = (top * (1 - mix) + low * mix)[:, None, :].astype(np.uint8)
    img[horizon:] = (105, 125, 118)
    return img


def _draw_road(
    img: np.ndarray, camera: PinholeCamera, pose: tuple[float, float, float], road: np.ndarray
) -> None:
    """The ridden path as a strip of ground quads (road: (N, 2, 2) left/right edge points)."""
    e, n, h = pose
    for i in range(len(road) - 1, 0, -1):
        quad = np.array([*road[i], *road[i - 1][::-1]])
        pts = np.column_stack([quad, np.zeros(4)])
        px, z = camera.project(pts, e, n, h)
        if (z < ROAD_NEAR_M).any() or z.min() > 90.0:
            continue
        shade = 90 + 3 * (i % 2)
        cv2.fillPoly(img, [np.round(px).astype(np.int32)], (shade, shade, shade + 4), cv2.LINE_AA)


def _draw_facade(
    img: np.ndarray, camera: PinholeCamera, pose: tuple[float, float, float], facade: Facade
) -> None:
    e, n, h = pose
    ground = np.array([[*facade.start_enu_m, 0.0], [*facade.end_enu_m, 0.0]])
    _, z = camera.project(ground, e, n, h)
    if (z < NEAR_M).all() or z.min() > 120.0:
        return
    s0, s1 = 0.0, 1.0
    if z[0] < NEAR_M:  # camera level: depth changes along the wall only, so clipping keeps a rectangle
        s0 = (NEAR_M - z[0]) / (z[1] - z[0])
    elif z[1] < NEAR_M:
        s1 = (NEAR_M - z[0]) / (z[1] - z[0])
    a = ground[0] + s0 * (ground[1] - ground[0])
    b = ground[0] + s1 * (ground[1] - ground[0])
    up = np.array([0.0, 0.0, facade.height_m])
    px, _ = camera.project(np.array([a + up, b + up, b, a]), e, n, h)
    tw = facade.texture.shape[1]
    _paste(img, facade.texture[:, round(s0 * tw) : max(round(s1 * tw), round(s0 * tw) + 1)], px)


def render_frame(
    camera: PinholeCamera, pose: tuple[float, float, float], scene: Scene, rng: np.random.Generator
) -> np.ndarray:
    """One BGR frame seen from ``pose`` (east_m, north_m, heading_deg), with sensor-like blur and noise."""
    e, n, h = pose
    img = _sky_and_ground(camera).copy()
    _draw_road(img, camera, pose, scene.road)
    depth = [
        float(camera.project(np.array([[*f.start_enu_m, 0.0], [*f.end_enu_m, 0.0]]), e, n, h)[1].mean())
        for f in scene.facades
    ]
    for i in np.argsort(depth)[::-1]:
        _draw_facade(img, camera, pose, scene.facades[i])
    pz = [float(camera.project(p.centre_enu_m[None], e, n, h)[1][0]) for p in scene.panels]
    for i in np.argsort(pz)[::-1]:
        panel = scene.panels[i]
        if not NEAR_M < pz[i] < 120.0:
            continue
        post = panel.post
        foot = np.array(
            [[post.east_m, post.north_m, 0.0], [post.east_m, post.north_m, panel.centre_enu_m[2]]]
        )
        px, z = camera.project(foot, e, n, h)
        thick = max(1, round(camera.focal_px * 0.06 / z.mean()))
        cv2.line(
            img,
            tuple(np.round(px[0]).astype(int)),
            tuple(np.round(px[1]).astype(int)),
            (115, 115, 115),
            thick,
            cv2.LINE_AA,
        )
        corners, _ = camera.project(panel.corners_enu_m, e, n, h)
        _paste(img, panel.texture if _faces_camera(panel, e, n) else panel.back, corners)
    img = cv2.GaussianBlur(img, (3, 3), 0.7).astype(np.float32)
    img += 3.0 * rng.standard_normal(img.shape, dtype=np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def _view_angle_deg(panel: Panel, east_m: float, north_m: float) -> float:
    """Angle between the face's normal and the ray from the sign to the camera."""
    f = np.radians(panel.post.facing_deg)
    to_cam = np.array([east_m - panel.post.east_m, north_m - panel.post.north_m])
    cos = (to_cam @ [np.sin(f), np.cos(f)]) / max(float(np.linalg.norm(to_cam)), 1e-9)
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _faces_camera(panel: Panel, east_m: float, north_m: float) -> bool:
    return _view_angle_deg(panel, east_m, north_m) < 90.0


def truth_boxes(
    camera: PinholeCamera, pose: tuple[float, float, float], panels: list[Panel], cfg: SimulationConfig
) -> list[tuple[Panel, tuple[float, float, float, float]]]:
    """The panels a detector should find in this frame, with their exact boxes (x1, y1, x2, y2)."""
    e, n, h = pose
    found = []
    for panel in panels:
        if np.hypot(panel.centre_enu_m[0] - e, panel.centre_enu_m[1] - n) > cfg.max_distance_m:
            continue
        if _view_angle_deg(panel, e, n) > cfg.max_view_angle_deg:
            continue
        px, z = camera.project(panel.outline_enu_m, e, n, h)
        if (z < NEAR_M).any():
            continue
        x1, y1 = px.min(axis=0)
        x2, y2 = px.max(axis=0)
        if x1 < 0 or y1 < 0 or x2 > camera.width_px or y2 > camera.height_px or x2 - x1 < cfg.min_box_px:
            continue
        found.append((panel, (float(x1), float(y1), float(x2), float(y2))))
    return found


# --- sensors ------------------------------------------------------------------------------------


def gauss_markov(
    rng: np.random.Generator, n: int, dt_s: float, sigma: float, tau_s: float, scale: np.ndarray | None = None
) -> np.ndarray:
    """First-order Gauss–Markov series with stationary standard deviation ``sigma`` (times ``scale``)."""
    phi = np.exp(-dt_s / tau_s)
    w = rng.normal(0.0, 1.0, n) * (np.ones(n) if scale is None else scale)
    drive = sigma * np.sqrt(1.0 - phi**2) * w
    drive[0] = sigma * w[0]  # start in the stationary distribution
    return np.asarray(lfilter([1.0], [1.0, -phi], drive))


def simulate_gps(
    traj: Trajectory, t_s: np.ndarray, cfg: SimulationConfig, rng: np.random.Generator
) -> tuple[pd.DataFrame, np.ndarray, np.ndarray]:
    """GPS fixes at trajectory times ``t_s``: table (without time), true error (N, 2) m, outlier mask."""
    n = len(t_s)
    dt = cfg.gps_interval_s
    quality_sigma = 0.35  # log-sd of the slowly drifting error size; E[quality²] = 1 keeps sigma the RMS
    quality = np.exp(gauss_markov(rng, n, dt, quality_sigma, 4 * cfg.gps_tau_s) - quality_sigma**2)
    sigma_axis = cfg.gps_sigma_m / np.sqrt(2.0)
    err = np.column_stack([gauss_markov(rng, n, dt, sigma_axis, cfg.gps_tau_s, quality) for _ in range(2)])
    jumps = rng.random(n) < cfg.gps_outlier_rate
    angle = rng.uniform(0, 2 * np.pi, n)
    size = rng.uniform(*cfg.gps_outlier_m, n)
    err[jumps] += np.column_stack([np.sin(angle), np.cos(angle)])[jumps] * size[jumps, None]
    # a phone's accuracy is the 68 % radius of its error model: 1.51 sigma per axis for 2-D Gaussian error
    accuracy = np.maximum(1.0, 1.51 * sigma_axis * quality * np.exp(rng.normal(0.0, 0.2, n)))
    east, north = traj.position(t_s)
    lon, lat = traj.frame.to_lonlat(east + err[:, 0], north + err[:, 1])
    speed = np.maximum(0.0, traj.speed_mps(t_s) + rng.normal(0.0, cfg.gps_speed_sigma_mps, n))
    bearing = (
        traj.heading_deg(t_s)
        + np.degrees(rng.normal(0.0, 1.0, n) * cfg.gps_speed_sigma_mps / np.maximum(speed, 0.1))
    ) % 360
    bearing[speed < 1.0] = np.nan  # phones report no course at walking pace
    table = pd.DataFrame(
        {
            "lat": np.round(lat, 8),
            "lon": np.round(lon, 8),
            "speed_mps": np.round(speed, 2),
            "bearing_deg": np.round(bearing, 1),
            "accuracy_m": np.round(accuracy, 1),
        }
    )
    return table, err, jumps


def simulate_imu(
    traj: Trajectory, t_s: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Accelerometer (m/s²), gyroscope (rad/s), magnetometer (µT) as (N, 3) in the phone's axes."""
    n = len(t_s)
    speed = traj.speed_mps(t_s)
    yaw = traj.yaw_rate_rad_s(t_s)
    heading = np.radians(traj.heading_deg(t_s))
    vib = (0.3 + 0.1 * speed)[:, None] * rng.normal(0.0, 1.0, (n, 3))
    bump = np.zeros(n)
    dt = float(np.median(np.diff(t_s))) if n > 1 else 0.1
    for i in np.flatnonzero((rng.random(n) < dt / 20.0) & (speed > 1.0)):
        width = max(1, round(0.3 / dt))
        bump[i : i + width] += (
            rng.uniform(4.0, 12.0) * np.sin(np.linspace(0, np.pi, width + 2)[1:-1])[: n - i]
        )
    acc = (
        np.column_stack([speed * yaw, GRAVITY_MPS2 + bump, -traj.forward_accel_mps2(t_s) - 0.3 * bump]) + vib
    )
    gyro = np.column_stack([0.02 * bump, -yaw, 0.01 * bump]) + rng.normal(
        0.0, [0.03, 0.01, 0.03], (n, 3)
    )  # yaw is the quiet axis
    horizontal, vertical = EARTH_FIELD_UT
    mag = np.column_stack(
        [-horizontal * np.sin(heading), np.full(n, -vertical), -horizontal * np.cos(heading)]
    ) + rng.normal(0.0, 0.5, (n, 3))
    return acc, gyro, mag


# --- writing ------------------------------------------------------------------------------------


def _iso(times_s: np.ndarray) -> list[str]:
    return [
        datetime.fromtimestamp(t, UTC).astimezone(TIME_ZONE).isoformat(timespec="milliseconds")
        for t in times_s
    ]


def _xyz_table(times_s: np.ndarray, values: np.ndarray, decimals: int) -> pd.DataFrame:
    table = pd.DataFrame(np.round(values, decimals), columns=["x", "y", "z"])
    table.insert(0, "time", _iso(times_s))
    return table


def _placeholder_jpeg() -> bytes:
    ok, buf = cv2.imencode(".jpg", np.full((1, 1, 3), 128, np.uint8))
    assert ok
    return buf.tobytes()


@contextlib.contextmanager
def _staging(out_dir: Path, force: bool) -> Iterator[Path]:
    """A scratch folder beside ``out_dir`` whose files replace the tour's only when all is written."""
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputExistsError(f"{out_dir} is a file; pass a folder for the simulated tour")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not force:
        raise OutputExistsError(
            f"{out_dir} exists and is not empty; pass --force to overwrite the tour in it"
        )
    with atomic_folder(out_dir) as stage:
        yield stage


def _config_json(cfg: SimulationConfig) -> dict[str, Any]:
    values = {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()}
    return {"geosigns_version": __version__, **values}


def simulate_tour(out_dir: Path, cfg: SimulationConfig, force: bool = False) -> SimulationResult:
    """Write a simulated tour (canonical format + truth files) to ``out_dir``; see the module docstring."""
    out_dir = Path(out_dir)
    catalogue = load_catalogue()
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(cfg.seed).spawn(6)]
    traj_rng, sign_rng, scene_rng, gps_rng, imu_rng, render_rng = rngs
    if cfg.noise_seed is not None:
        noise = np.random.SeedSequence((cfg.seed, cfg.noise_seed)).spawn(3)
        gps_rng, imu_rng, render_rng = (np.random.default_rng(s) for s in noise)
    pad_s = 5.0
    span_s = (cfg.n_frames - 1) * cfg.frame_interval_s
    if cfg.ride is not None:
        traj = ride_trajectory(cfg.ride)
        t0 = cfg.ride_start_s + pad_s
        if t0 + span_s + pad_s > traj.duration_s:
            raise GeosignsError(
                f"the ride {cfg.ride.name} lasts {traj.duration_s:.0f} s: too short for "
                f"{cfg.n_frames} frames from {cfg.ride_start_s:.0f} s on; ask for fewer frames"
            )
    else:
        frame = LocalFrame(cfg.origin_lat, cfg.origin_lon)
        traj = synthetic_trajectory(traj_rng, span_s + 2 * pad_s, frame, cfg.cruise_speed_mps)
        t0 = pad_s
    t_frames = t0 + np.arange(cfg.n_frames) * cfg.frame_interval_s
    seen = (float(t_frames[0]), float(t_frames[-1]))
    if cfg.mapillary is not None:
        posts = mapillary_posts(traj, seen, cfg.mapillary, cfg, sign_rng)
    else:
        posts = place_signs_along(traj, seen, catalogue, cfg, sign_rng)
    panels = build_panels(posts, catalogue, cfg, sign_rng)
    camera = cfg.camera
    clock = cfg.start_time_s - t0  # epoch seconds = trajectory time + clock

    files = [f"frame_{k:05d}.jpg" for k in range(cfg.n_frames)]
    cam_e, cam_n = traj.position(t_frames)
    cam_h = traj.heading_deg(t_frames)
    poses = list(zip(cam_e.tolist(), cam_n.tolist(), cam_h.tolist(), strict=True))

    with _staging(out_dir, force) as stage:
        images = stage / "images"
        images.mkdir()
        rows = []
        for file, pose in zip(files, poses, strict=True):
            for panel, box in truth_boxes(camera, pose, panels, cfg):
                rows.append((file, panel.sign.code, 1.0, *np.round(box, 2), panel.sign_id))
        truth = pd.DataFrame(rows, columns=[*DETECTION_COLUMNS, "sign_id"])
        if cfg.render:
            scene = Scene(panels, _facades(traj, scene_rng), _road_edges(traj, seen))
            for file, pose in zip(files, poses, strict=True):
                img = render_frame(camera, pose, scene, render_rng)
                ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
                if not ok:
                    raise GeosignsError(f"could not encode {file} as JPEG")
                (images / file).write_bytes(buf.tobytes())
        else:
            placeholder = _placeholder_jpeg()
            for file in files:
                (images / file).write_bytes(placeholder)

        t_gps = np.arange(seen[0] - pad_s + 0.37, seen[1] + pad_s, cfg.gps_interval_s)
        gps, gps_err, gps_jumps = simulate_gps(traj, t_gps, cfg, gps_rng)
        gps.insert(0, "time", _iso(t_gps + clock))
        t_imu = np.arange(seen[0] - pad_s + 0.05, seen[1] + pad_s, 1.0 / cfg.imu_rate_hz)
        acc, gyro, mag = simulate_imu(traj, t_imu, imu_rng)

        lon, lat = traj.frame.to_lonlat(cam_e, cam_n)
        times = _iso(t_frames + clock)
        pd.DataFrame({"file": files, "time": times}).to_csv(stage / "frames.csv", index=False)
        pd.DataFrame(
            {
                "file": files,
                "time": times,
                "lat": np.round(lat, 8),
                "lon": np.round(lon, 8),
                "heading_deg": np.round(cam_h, 2),
            }
        ).to_csv(stage / "truth_track.csv", index=False)
        gps.to_csv(stage / "gps.csv", index=False)
        _xyz_table(t_imu + clock, acc, 3).to_csv(stage / "accelerometer.csv", index=False)
        _xyz_table(t_imu + clock, gyro, 4).to_csv(stage / "gyroscope.csv", index=False)
        _xyz_table(t_imu + clock, mag, 2).to_csv(stage / "magnetometer.csv", index=False)
        truth.to_csv(stage / "truth_detections.csv", index=False)
        _write_ground_truth(stage / "ground_truth.geojson", panels, traj.frame)
        (stage / "tour.toml").write_text(
            f"# simulated by geosigns simulate (seed {cfg.seed}); ground truth in ground_truth.geojson\n"
            f"[camera]\nhfov_deg = {cfg.hfov_deg}\n"
            f"image_width_px = {cfg.image_width_px}\nimage_height_px = {cfg.image_height_px}\n",
            encoding="utf-8",
        )
        (stage / "simulation.json").write_text(
            json.dumps(_config_json(cfg), indent=2) + "\n", encoding="utf-8"
        )

    rms = float(np.sqrt(np.mean(np.sum(gps_err[~gps_jumps] ** 2, axis=1))))
    log.info(
        "simulated %d frames, %d posts, %d truth boxes in %s", cfg.n_frames, len(posts), len(truth), out_dir
    )
    return SimulationResult(
        out_dir, cfg.n_frames, len(posts), len(panels), len(truth), rms, int(gps_jumps.sum()), cfg.render
    )


def _road_edges(traj: Trajectory, seen_s: tuple[float, float], half_width_m: float = 3.0) -> np.ndarray:
    """Left/right edge points (N, 2, 2) every metre along the route, up to 100 m beyond the last frame."""
    d_lo, d_hi = np.interp(seen_s, traj.time_s, traj.distance_samples_m)
    d = np.arange(max(0.0, d_lo - 10.0), min(traj.distance_samples_m[-1], d_hi + 100.0), 1.0)
    t = traj.time_at_distance(d)
    e, n = traj.position(t)
    h = np.radians(traj.heading_deg(t))
    right = np.column_stack([np.cos(h), -np.sin(h)]) * half_width_m
    centre = np.column_stack([e, n])
    return np.stack([centre - right, centre + right], axis=1)


def _write_ground_truth(path: Path, panels: list[Panel], frame: LocalFrame) -> None:
    east = np.array([p.post.east_m for p in panels])
    north = np.array([p.post.north_m for p in panels])
    lon, lat = frame.to_lonlat(east, north) if panels else (np.array([]), np.array([]))
    gdf = gpd.GeoDataFrame(
        {
            "traffic_sign": [p.sign.code for p in panels],
            "direction": [round(p.post.facing_deg, 1) for p in panels],
            "sign_id": [p.sign_id for p in panels],
            "post_id": [p.post.post_id for p in panels],
            "post_traffic_sign": [p.post.traffic_sign for p in panels],
            "kind": [p.sign.kind for p in panels],
        },
        geometry=gpd.points_from_xy(lon, lat),
        crs=CRS,
    )
    write_geojson(gdf, path)
