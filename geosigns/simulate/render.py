"""The pinhole camera: frames rendered from a pose, and the exact boxes a detector should find."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from geosigns.geometry import focal_length_px
from geosigns.simulate.scene import Facade, Panel, Scene

if TYPE_CHECKING:
    from geosigns.simulate.writer import SimulationConfig

NEAR_M = 0.5
ROAD_NEAR_M = 2.0  # the ground under the first ~3 m is below the image anyway


@dataclass(frozen=True)
class PinholeCamera:
    """A rectilinear camera, level or tilted up by ``pitch_deg`` (a phone on a handlebar is rarely level);
    pixel coordinates are continuous (pixel i spans [i, i+1))."""

    hfov_deg: float
    width_px: int
    height_px: int
    height_m: float = 1.1
    pitch_deg: float = 0.0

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
        ahead = d[:, 0] * np.sin(h) + d[:, 1] * np.cos(h)
        p = np.radians(self.pitch_deg)
        z = ahead * np.cos(p) + d[:, 2] * np.sin(p)
        y = d[:, 2] * np.cos(p) - ahead * np.sin(p)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.width_px / 2 + self.focal_px * x / z
            v = self.height_px / 2 - self.focal_px * y / z
        return np.column_stack([u, v]), z

    @property
    def horizon_px(self) -> int:
        """The image row of the horizon (the middle for a level camera; lower when tilted up)."""
        row = self.height_px / 2 + self.focal_px * np.tan(np.radians(self.pitch_deg))
        return int(np.clip(round(row), 0, self.height_px))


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
    horizon = camera.horizon_px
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


def fit_backdrop(photo: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """A BGR photo cut to the frame's aspect about its centre and resized to the frame."""
    h, w = photo.shape[:2]
    aspect = camera.width_px / camera.height_px
    cw, ch = (w, round(w / aspect)) if w / h < aspect else (round(h * aspect), h)
    x0, y0 = (w - cw) // 2, (h - ch) // 2
    crop = photo[y0 : y0 + ch, x0 : x0 + cw]
    shrink = cw > camera.width_px
    return cv2.resize(
        crop,
        (camera.width_px, camera.height_px),
        interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR,
    )


def render_frame(
    camera: PinholeCamera,
    pose: tuple[float, float, float],
    scene: Scene,
    rng: np.random.Generator,
    backdrop: np.ndarray | None = None,
) -> np.ndarray:
    """One BGR frame seen from ``pose`` (east_m, north_m, heading_deg), with sensor-like blur and noise.

    ``backdrop`` (a frame-sized BGR photo, :func:`fit_backdrop`) replaces the drawn sky, road and
    façades: the posts stand in front of a real street, whose clutter the drawn scenery lacks."""
    e, n, h = pose
    if backdrop is not None:
        img = backdrop.copy()
    else:
        img = _sky_and_ground(camera).copy()
        _draw_road(img, camera, pose, scene.road)
        depth = [
            float(camera.project(np.array([[*f.start_enu_m, 0.0], [*f.end_enu_m, 0.0]]), e, n, h)[1].mean())
            for f in scene.facades
        ]
        for i in np.argsort(depth)[::-1]:
            _draw_facade(img, camera, pose, scene.facades[i])
    pz = [float(camera.project(p.centre_enu_m[None], e, n, h)[1][0]) for p in scene.panels]
    # post by post, farthest first: its pole, then its panels, so that a post's pole never crosses its
    # own plate (a main sign and its plate hang at one depth: panel by panel, the main sign's pole
    # was painted over the plate below it in about two frames of three)
    posts: dict[int, list[int]] = {}
    for i, panel in enumerate(scene.panels):
        if NEAR_M < pz[i] < 120.0:
            posts.setdefault(id(panel.post), []).append(i)
    for members in sorted(posts.values(), key=lambda m: -max(pz[i] for i in m)):
        post = scene.panels[members[0]].post
        top_m = max(float(scene.panels[i].centre_enu_m[2]) for i in members)
        foot = np.array([[post.east_m, post.north_m, 0.0], [post.east_m, post.north_m, top_m]])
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
        for i in sorted(members, key=lambda i: -pz[i]):
            panel = scene.panels[i]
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
