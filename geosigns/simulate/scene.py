"""The simulated world beside a route: sign posts and their panels, building fronts, the road.

Posts come from the catalogue passed in: placed along the route with its main signs in a seeded order
(a plate joins where its ``under`` allows), or the real signs of a Mapillary layout near a ride. Each
panel's face is :func:`geosigns.simulate.drawings.sign_face` of its catalogue entry.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import geopandas as gpd
import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from geosigns.catalogue import Catalogue, SignClass, join_codes
from geosigns.errors import DatasetError, GeosignsError
from geosigns.geometry import angle_diff_deg
from geosigns.simulate.drawings import POLYGONS, draw_sign_back, sign_face
from geosigns.simulate.trajectory import Trajectory

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from geosigns.simulate.writer import SimulationConfig

PANEL_GAP_M = 0.05


@dataclass(frozen=True)
class SignPost:
    post_id: int
    east_m: float
    north_m: float
    facing_deg: float  # compass direction the faces look (toward the approaching rider)
    codes: tuple[str, ...]  # top to bottom: the main sign, then its plates
    size_factor: float = 1.0  # the faces' size on the catalogue's (size class 2): 0.7 is class 1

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


def build_panels(
    posts: list[SignPost],
    catalogue: Catalogue,
    cfg: SimulationConfig,
    rng: np.random.Generator,
    template_dir: Path | None = None,
) -> list[Panel]:
    """The sign faces of ``posts`` in 3-D, main sign on top, each a little faded (shade 0.8–1.05).

    ``template_dir``: where the catalogue's relative template paths start (its file's folder).
    """
    panels: list[Panel] = []
    for post in posts:
        signs = [catalogue[c] for c in post.codes]
        f = np.radians(post.facing_deg)
        # the viewer looks along -facing; their right hand points this way:
        across = np.array([-np.cos(f), np.sin(f), 0.0])
        up = np.array([0.0, 0.0, 1.0])
        metres = post.size_factor / 1000.0  # per catalogue millimetre
        top = cfg.sign_bottom_m + sum(s.height_mm * metres for s in signs) + PANEL_GAP_M * (len(signs) - 1)
        shade = rng.uniform(0.8, 1.05)
        for sign in signs:
            w, h = sign.width_mm * metres, sign.height_mm * metres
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
            elif sign.shape in POLYGONS:
                unit = np.array(POLYGONS[sign.shape])  # x right, y down in the face's unit square
                outline = (
                    centre + np.outer((unit[:, 0] - 0.5) * w, across) + np.outer((0.5 - unit[:, 1]) * h, up)
                )
            else:
                outline = corners
            face = sign_face(sign, template_dir).copy()
            face[..., :3] = np.clip(face[..., :3] * shade, 0, 255).astype(np.uint8)
            panels.append(
                Panel(len(panels), post, sign, centre, corners, outline, face, draw_sign_back(sign))
            )
    return panels


def _main_and_plates(catalogue: Catalogue) -> tuple[list[str], list[SignClass]]:
    main = [s.code for s in catalogue.signs if s.kind == "main"]
    plates = [s for s in catalogue.signs if s.kind == "plate"]
    if not main:
        raise GeosignsError('the sign catalogue has no main sign (kind = "main") to put on a post')
    return main, plates


def plates_for(code: str, plates: list[SignClass]) -> list[str]:
    """The plates that may hang under main sign ``code``: those whose ``under`` names it or is empty."""
    return [p.code for p in plates if not p.under or code in p.under]


def mapillary_codes(catalogue: Catalogue, vz: int) -> tuple[str, ...]:
    """The catalogue's main signs of German sign number ``vz`` (Mapillary's ``VZ``): 241 → 241-30, 241-31."""
    number = str(vz)
    return tuple(
        s.code
        for s in catalogue.signs
        if s.kind == "main" and s.code.split(":", 1)[-1].split("-", 1)[0] == number
    )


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
        fitting = plates_for(code, plates)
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
    catalogue: Catalogue,
    cfg: SimulationConfig,
    rng: np.random.Generator,
) -> list[SignPost]:
    """The real signs of a Mapillary layout beside the ridden part of the route.

    ``VZ`` is the German sign number (237, 240, 241 in the Berlin layout); a sign becomes the
    catalogue's main sign of that number, one of them at random where there are several (241-30/-31).
    Numbers the catalogue lacks are left out.
    """
    try:
        layout = gpd.read_file(path, engine="pyogrio")
    except Exception as exc:  # pyogrio raises several unrelated types for unreadable files
        raise DatasetError(f"cannot read the sign layout {path}: {exc}") from exc
    if "VZ" not in layout.columns:
        raise DatasetError(f"{path}: no 'VZ' property; expected the Mapillary layout of signs 237/240/241")
    numbers = pd.to_numeric(layout["VZ"], errors="coerce")
    usable = (
        layout.geometry.notna()
        & ~layout.geometry.is_empty
        & (layout.geom_type == "Point")
        & np.isfinite(numbers)
    )
    usable &= numbers == np.round(numbers)
    if not usable.all():  # a hand-made layout: lines, empty geometries, sign numbers that are no numbers
        log.warning(
            "%s: left out %d features that are no point or whose VZ is no sign number",
            path,
            int((~usable).sum()),
        )
        layout, numbers = layout[usable.to_numpy()], numbers[usable]
    if layout.empty:
        raise DatasetError(f"{path}: no feature is a point with a sign number in 'VZ'")
    layout = layout.assign(VZ=numbers.astype(np.int64))
    keep = (traj.time_s >= t_span_s[0]) & (traj.time_s <= t_span_s[1])
    route = np.column_stack([traj.east_m[keep], traj.north_m[keep]])
    headings = traj.heading_samples_rad[keep]
    east, north = traj.frame.to_local(layout.geometry.x.to_numpy(), layout.geometry.y.to_numpy())
    dist, idx = cKDTree(route).query(np.column_stack([east, north]))
    posts: list[SignPost] = []
    for i in np.flatnonzero((dist <= cfg.max_mapillary_offset_m) & (dist >= 1.0)):
        codes = mapillary_codes(catalogue, int(layout["VZ"].iloc[i]))
        if not codes:
            continue
        facing = (np.degrees(headings[idx[i]]) + 180.0 + _jitter(rng, cfg.facing_jitter_deg)) % 360.0
        posts.append(
            SignPost(len(posts), float(east[i]), float(north[i]), float(facing), (str(rng.choice(codes)),))
        )
    return posts


def _jitter(rng: np.random.Generator, sigma: float) -> float:
    return float(np.clip(rng.normal(0.0, sigma), -2.5 * sigma, 2.5 * sigma))


def facades(traj: Trajectory, rng: np.random.Generator) -> list[Facade]:
    """Building fronts 9–16 m either side of the route: clutter and parallax for the detector."""
    fronts: list[Facade] = []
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
                fronts.append(Facade(start, end, height, _facade_texture(rng, length, height)))
            d += length + rng.uniform(1.0, 8.0)
    return fronts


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


def road_edges(traj: Trajectory, seen_s: tuple[float, float], half_width_m: float = 3.0) -> np.ndarray:
    """Left/right edge points (N, 2, 2) every metre along the route, up to 100 m beyond the last frame."""
    d_lo, d_hi = np.interp(seen_s, traj.time_s, traj.distance_samples_m)
    d = np.arange(max(0.0, d_lo - 10.0), min(traj.distance_samples_m[-1], d_hi + 100.0), 1.0)
    t = traj.time_at_distance(d)
    e, n = traj.position(t)
    h = np.radians(traj.heading_deg(t))
    right = np.column_stack([np.cos(h), -np.sin(h)]) * half_width_m
    centre = np.column_stack([e, n])
    return np.stack([centre - right, centre + right], axis=1)
