"""Simulated tours with known truth: measure localization without hand-labelled rides.

A tour is a ground-truth trajectory (``trajectory``: synthetic, or a smoothed real SimRa ride), sign
posts beside it (``scene``: the signs of the catalogue in ``SimulationConfig.catalogue``, placed along
the route, or the real Mapillary layout near a ride), a level pinhole camera looking along the
direction of travel at 1 fps (``render``; drawn sky, road and façades, or street photos behind the
posts, ``SimulationConfig.backdrops``), and phone-like sensor series derived from the same motion
(``sensors``):

* GPS at 1 Hz with Gauss–Markov (first-order autoregressive) error per axis — time-correlated like a
  phone's, so that all sightings of one sign share most of the error, as on a real ride — whose size
  drifts slowly; the reported ``accuracy_m`` follows that drift (the 68 % radius of the current
  error distribution, with jitter), and ~1.5 % of the fixes jump 10–30 m without the accuracy saying so;
  optionally multipath bursts (``gps_burst_rate``: from that share of the fixes on, 8 s of fixes sit
  15 m off). Speed and bearing come from the true motion (a phone's Doppler), untouched by either.
* accelerometer (gravity + motion + vibration + bumps), gyroscope (yaw rate + noise) and
  magnetometer (Earth's field in Berlin, declination ignored) at 10 Hz in the phone's axes: portrait on
  the handlebar, screen toward the rider, so x = right, y = up, z = backward.

Written in the canonical tour format (docs/tour-format.md), plus the truth: ``ground_truth.geojson``
(one point per sign panel: ``traffic_sign``, ``direction`` = compass direction the face looks,
``sign_id``, ``post_id``, ``post_traffic_sign`` as OSM writes a post, e.g. ``DE:239,1022-10``,
``width_mm``: the catalogue's width × the post's size factor, ``SimulationConfig.sign_sizes``),
``truth_detections.csv`` (the exact boxes in the detect CSV format, score 1, plus the ``sign_id``
they show), ``truth_track.csv`` (the true camera pose per frame) and ``simulation.json`` (the
configuration). This module writes them; every file goes to a scratch folder first
(:func:`geosigns.atomic.atomic_folder`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd

from geosigns import __version__
from geosigns.atomic import atomic_folder
from geosigns.catalogue import load_catalogue
from geosigns.errors import GeosignsError, OutputExistsError
from geosigns.geometry import LocalFrame
from geosigns.records import DETECTION_COLUMNS
from geosigns.simulate.render import PinholeCamera, fit_backdrop, render_frame, truth_boxes
from geosigns.simulate.scene import (
    Panel,
    Scene,
    build_panels,
    facades,
    mapillary_posts,
    place_signs_along,
    road_edges,
)
from geosigns.simulate.sensors import simulate_gps, simulate_imu
from geosigns.simulate.trajectory import ride_trajectory, synthetic_trajectory

log = logging.getLogger(__name__)

TIME_ZONE = timezone(timedelta(hours=2))  # written times carry a Berlin summer offset
STREAMS = 6  # route, signs, scenery, GPS, IMU, render: spawned from the seed
SIZE_STREAM, BACKDROP_STREAM = STREAMS, STREAMS + 1  # own streams: drawing them changes nothing else


SIZE_CLASS_MIX = (0.7, 1.0, 1.0, 1.0, 1.25)
"""``SimulationConfig.sign_sizes`` for VwV-StVO size classes 1 / 2 / 3 of a round sign (420 / 600 / 750 mm)
at 1:3:1, on class 2's 600 mm (the catalogue's)."""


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
    # signs: the classes of this catalogue TOML (None: the built-in German one), placed along the route,
    # or the Mapillary layout (GeoJSON with VZ) near the route
    catalogue: Path | None = None
    mapillary: Path | None = None
    sign_spacing_m: float = 45.0
    plate_probability: float = 0.35
    left_side_probability: float = 0.2
    sign_offset_m: tuple[float, float] = (2.0, 6.0)
    max_mapillary_offset_m: float = 12.0
    facing_jitter_deg: float = 8.0
    sign_bottom_m: float = 2.0  # lower edge of the lowest panel above the ground
    # each post's size on the catalogue's, drawn uniformly: real signs come in VwV-StVO size classes
    # (round: 420 / 600 / 750 mm), and SIZE_CLASS_MIX mixes classes 1-3 at 1:3:1
    sign_sizes: tuple[float, ...] = (1.0,)
    # camera
    hfov_deg: float = 60.0
    image_width_px: int = 960
    image_height_px: int = 540
    camera_height_m: float = 1.1
    camera_pitch_deg: float = 0.0  # tilted up (the frames only: the phone's sensors are not tilted with it)
    max_distance_m: float = 40.0
    min_box_px: float = 10.0
    max_view_angle_deg: float = 75.0  # between the sign's face normal and the ray to the camera
    # GPS (sigma is the horizontal RMS error, i.e. sigma/sqrt(2) per axis)
    gps_sigma_m: float = 3.0
    gps_tau_s: float = 30.0
    gps_interval_s: float = 1.0
    gps_outlier_rate: float = 0.015
    gps_outlier_m: tuple[float, float] = (10.0, 30.0)
    # multipath bursts: from a share of the fixes on, gps_burst_s of fixes sit gps_burst_m off in a random
    # direction (what ingest's gps_bursts shifts back); none by default
    gps_burst_rate: float = 0.0
    gps_burst_s: float = 8.0
    gps_burst_m: float = 15.0
    gps_speed_sigma_mps: float = 0.3
    # inertial sensors
    imu_rate_hz: float = 10.0
    # street photos (JPEG/PNG) behind the posts instead of the drawn scenery, one per frame in a seeded
    # order (cut to the frame's aspect and resized): a real street's clutter, whose false boxes the drawn
    # scenery never provokes; photos must show none of the catalogue's signs (those have no truth)
    backdrops: tuple[Path, ...] = ()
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
        if not self.sign_sizes or min(self.sign_sizes) <= 0:
            problems.append("sign_sizes must be one or more positive factors")
        if not -45.0 < self.camera_pitch_deg < 45.0:
            problems.append("camera_pitch_deg must be between -45 and 45")
        if self.gps_sigma_m < 0:
            problems.append("gps_sigma_m must not be negative")
        if not 0 <= self.gps_outlier_rate <= 1:
            problems.append("gps_outlier_rate must be between 0 and 1")
        if not 0 <= self.gps_burst_rate <= 1 or self.gps_burst_s <= 0 or self.gps_burst_m < 0:
            problems.append("gps_burst_rate must be between 0 and 1, gps_burst_s positive, gps_burst_m >= 0")
        if not 1 <= self.jpeg_quality <= 100:
            problems.append("jpeg_quality must be between 1 and 100")
        if problems:
            raise GeosignsError("simulation settings: " + "; ".join(problems))

    @property
    def camera(self) -> PinholeCamera:
        size = (self.image_width_px, self.image_height_px)
        return PinholeCamera(self.hfov_deg, *size, self.camera_height_m, self.camera_pitch_deg)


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


def simulation_record(cfg: SimulationConfig) -> dict[str, Any]:
    """The configuration as written to simulation.json; ``catalogue`` only when not the built-in one."""
    values = {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()}
    values["backdrops"] = [str(p) for p in cfg.backdrops]
    if cfg.catalogue is None:
        del values["catalogue"]
    return {"geosigns_version": __version__, **values}


def simulate_tour(out_dir: Path, cfg: SimulationConfig, force: bool = False) -> SimulationResult:
    """Write a simulated tour (canonical format + truth files) to ``out_dir``; see the module docstring."""
    out_dir = Path(out_dir)
    catalogue = load_catalogue(cfg.catalogue)
    template_dir = Path(cfg.catalogue).parent if cfg.catalogue is not None else None
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(cfg.seed).spawn(STREAMS)]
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
        posts = mapillary_posts(traj, seen, cfg.mapillary, catalogue, cfg, sign_rng)
    else:
        posts = place_signs_along(traj, seen, catalogue, cfg, sign_rng)
    if set(cfg.sign_sizes) != {1.0}:  # a random stream of its own: the rest of the tour unchanged
        size_rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(SIZE_STREAM,)))
        sizes = size_rng.choice(np.asarray(cfg.sign_sizes, dtype=float), len(posts))
        posts = [dataclasses.replace(p, size_factor=float(f)) for p, f in zip(posts, sizes, strict=True)]
    panels = build_panels(posts, catalogue, cfg, sign_rng, template_dir)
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
            scene = Scene(panels, facades(traj, scene_rng), road_edges(traj, seen))
            backdrops = backdrop_order(cfg)
            for k, (file, pose) in enumerate(zip(files, poses, strict=True)):
                backdrop = _backdrop(backdrops[k % len(backdrops)], camera) if backdrops else None
                img = render_frame(camera, pose, scene, render_rng, backdrop)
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
            json.dumps(simulation_record(cfg), indent=2) + "\n", encoding="utf-8"
        )

    clean = gps_err[~gps_jumps]  # every fix an outlier (a burst rate of 1): no RMS to state
    rms = float(np.sqrt(np.mean(np.sum(clean**2, axis=1)))) if len(clean) else float("nan")
    log.info(
        "simulated %d frames, %d posts, %d truth boxes in %s", cfg.n_frames, len(posts), len(truth), out_dir
    )
    return SimulationResult(
        out_dir, cfg.n_frames, len(posts), len(panels), len(truth), rms, int(gps_jumps.sum()), cfg.render
    )


def backdrop_order(cfg: SimulationConfig) -> list[Path]:
    """The backdrop photos in a seeded order of their own random stream (the tour is otherwise the same):
    frame k shows photo k modulo their number."""
    if not cfg.backdrops:
        return []
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(BACKDROP_STREAM,)))
    return [cfg.backdrops[i] for i in rng.permutation(len(cfg.backdrops))]


def _backdrop(path: Path, camera: PinholeCamera) -> np.ndarray:
    photo = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if photo is None:
        raise GeosignsError(f"cannot read the backdrop photo {path}; pass JPEG or PNG street photos")
    return fit_backdrop(photo, camera)


def _write_ground_truth(path: Path, panels: list[Panel], frame: LocalFrame) -> None:
    """One RFC 7946 point per panel (WGS84 lon/lat), laid out as geosigns' GeoJSON layers are."""
    east = np.array([p.post.east_m for p in panels])
    north = np.array([p.post.north_m for p in panels])
    lon, lat = frame.to_lonlat(east, north) if panels else (np.array([]), np.array([]))
    features = [
        {
            "type": "Feature",
            "properties": {
                "traffic_sign": p.sign.code,
                "direction": round(p.post.facing_deg, 1),
                "sign_id": p.sign_id,
                "post_id": p.post.post_id,
                "post_traffic_sign": p.post.traffic_sign,
                "kind": p.sign.kind,
                "width_mm": round(p.sign.width_mm * p.post.size_factor, 1),
            },
            "geometry": {"type": "Point", "coordinates": [float(x), float(y)]},
        }
        for p, x, y in zip(panels, lon, lat, strict=True)
    ]
    with path.open("w", encoding="utf-8") as fh:
        json.dump({"type": "FeatureCollection", "features": features}, fh, ensure_ascii=False, indent=1)
        fh.write("\n")


def ride_with_placeholder_frames(ride: Path, tour_dir: Path, interval_s: float = 1.0) -> int:
    """A tour folder from one real SimRa ride: the ride file (its GPS and IMU as recorded) plus a tiny grey
    frame every ``interval_s`` of its GPS span, for measuring frame selection on real sensors without
    photos. Returns the number of frames; GeosignsError when the ride's span is implausible."""
    import shutil

    from geosigns.ingest.simra import read_simra

    gps_times_s = read_simra(ride).gps["time_s"]
    start_s, end_s = float(gps_times_s.min()), float(gps_times_s.max())
    if not 0 < end_s - start_s < 86_400:
        raise GeosignsError(f"{ride.name}: implausible ride span {start_s}..{end_s} s")
    (tour_dir / "images").mkdir(parents=True)
    shutil.copy(ride, tour_dir / ride.name)
    ok, jpeg = cv2.imencode(".jpg", np.full((24, 32, 3), 128, np.uint8))
    assert ok
    rows = ["file,time"]
    for i, time_s in enumerate(np.arange(np.ceil(start_s), end_s, interval_s)):
        name = f"frame_{i:05d}.jpg"
        (tour_dir / "images" / name).write_bytes(jpeg.tobytes())
        rows.append(f"{name},{time_s:.3f}")
    (tour_dir / "frames.csv").write_text("\n".join(rows) + "\n")
    return len(rows) - 1
