"""Rerun recording (``.rrd``, rerun-sdk 0.41): what the pipeline saw, kept, detected and mapped.

Open it with ``rerun OUT/tour.rrd``. One ``log_*`` function per kind of data, each writing to one
place in the entity tree:

    camera/image                 Pinhole (static) + the frame's JPEG bytes (EncodedImage, not decoded)
    camera/image/detections      Boxes2D, labelled "<code> <score>"
    world/track                  the whole ride (GeoLineStrings, static)
    world/position               where the rider is at the current time (GeoPoints)
    world/observations           single-view sign estimates at the time of their frame, with the
    world/observations/rays      ray from the camera to each estimate (why the sign landed there)
    world/signs                  fused signs (static), circle radius = accuracy_m in metres
    sensors/accel/norm, sensors/speed_mps, sensors/gps_accuracy_m   Scalars time series
    filter/keep, filter/log      the motion filter's verdict per frame (Scalars 0/1, TextLog with reasons)

Timeline ``time``: the frame/sensor time as an absolute timestamp (Unix epoch seconds, UTC).
Class ids come from one AnnotationContext at the root, so boxes and signs share labels and colours.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

from geosigns.atomic import atomic_path
from geosigns.errors import GeosignsError
from geosigns.geometry import focal_length_px

if TYPE_CHECKING:
    import geopandas as gpd

    from geosigns.records import Camera, Tour

TIMELINE = "time"
BOX_MATCH_PX = 0.01  # a box and the observation made from it: the same corners, up to the files' rounding
_PALETTE = [(230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180), (70, 240, 240)]


def class_ids(codes: Iterable[str]) -> dict[str, int]:
    """Stable small ids (from 1) for the sign values that appear, in sorted order."""
    return {code: i for i, code in enumerate(sorted({str(c) for c in codes}), start=1)}


def log_class_labels(rec: rr.RecordingStream, ids: Mapping[str, int]) -> None:
    infos = [
        rr.AnnotationInfo(id=i, label=code, color=_PALETTE[i % len(_PALETTE)]) for code, i in ids.items()
    ]
    rec.log("/", rr.AnnotationContext(infos), static=True)


def log_camera(rec: rr.RecordingStream, camera: Camera, width_px: int, height_px: int) -> None:
    """Static pinhole from the horizontal angle of view: f = (w/2) / tan(hfov/2)."""
    focal_px = focal_length_px(camera.hfov_deg, width_px)
    rec.log(
        "camera/image",
        rr.Pinhole(focal_length=focal_px, width=width_px, height=height_px),
        static=True,
    )


def log_frame(rec: rr.RecordingStream, time_s: float, jpeg: bytes) -> None:
    rec.set_time(TIMELINE, timestamp=time_s)
    rec.log("camera/image", rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))


def log_detections(
    rec: rr.RecordingStream,
    time_s: float,
    boxes: pd.DataFrame,
    ids: Mapping[str, int],
    fates: Sequence[str] | None = None,
) -> None:
    """The frame's boxes, each labelled with its class, score and what became of it (``fates``, from
    :func:`box_fates`); an empty table clears the previous frame's boxes."""
    rec.set_time(TIMELINE, timestamp=time_s)
    xyxy = boxes[["x1", "y1", "x2", "y2"]].to_numpy(dtype=float).reshape(-1, 4)
    labels = [f"{c} {s:.2f}" for c, s in zip(boxes["class"], boxes["score"], strict=True)]
    if fates is not None:
        labels = [f"{label} · {fate}" for label, fate in zip(labels, fates, strict=True)]
    rec.log(
        "camera/image/detections",
        rr.Boxes2D(
            array=xyxy,
            array_format=rr.Box2DFormat.XYXY,
            labels=labels,
            class_ids=[ids.get(str(c), 0) for c in boxes["class"]],
            show_labels=True,
        ),
    )


def box_fates(boxes: pd.DataFrame, observations: pd.DataFrame | None) -> list[str] | None:
    """What became of each of one frame's boxes: ``sign N``, ``not mapped: <why>`` (the observation's
    ``not_mapped``), or ``not localized`` (no observation: beyond ``max_distance_m``, or no pose);
    None where the observations do not carry their boxes."""
    corners = ["x1", "y1", "x2", "y2"]
    fates = ["not localized"] * len(boxes)
    if observations is None or not len(observations) or not len(boxes):
        return fates
    if not set(corners) <= set(observations.columns):
        return None
    seen = observations[corners].to_numpy(dtype=float)
    for k, box in enumerate(boxes[corners].to_numpy(dtype=float)):
        gap = np.abs(seen - box).max(axis=1)
        nearest = int(np.argmin(gap))
        if gap[nearest] > BOX_MATCH_PX:
            continue
        row = observations.iloc[nearest]
        sign_id = int(row.get("sign_id", -1))
        reason = row.get("not_mapped")
        why = reason if isinstance(reason, str) else "unknown"
        fates[k] = f"sign {sign_id}" if sign_id >= 0 else f"not mapped: {why}"
    return fates


def log_track(rec: rr.RecordingStream, lat_lon: np.ndarray) -> None:
    """The whole ride as one static line (``lat_lon``: N×2 degrees)."""
    if len(lat_lon) >= 2:
        rec.log(
            "world/track",
            rr.GeoLineStrings(lat_lon=[lat_lon], radii=rr.Radius.ui_points(2.0), colors=[0, 90, 255]),
            static=True,
        )


def log_position(rec: rr.RecordingStream, time_s: float, lat: float, lon: float) -> None:
    rec.set_time(TIMELINE, timestamp=time_s)
    rec.log(
        "world/position",
        rr.GeoPoints(lat_lon=[lat, lon], radii=rr.Radius.ui_points(6.0), colors=[255, 200, 0]),
    )


def log_observations(
    rec: rr.RecordingStream, time_s: float, observations: gpd.GeoDataFrame, ids: Mapping[str, int]
) -> None:
    """One frame's single-view estimates and the camera→sign rays they came from; an empty table clears
    the previous frame's (the map would show them at every later frame)."""
    rec.set_time(TIMELINE, timestamp=time_s)
    points = np.column_stack([observations.geometry.y, observations.geometry.x]).reshape(-1, 2)
    rec.log(
        "world/observations",
        rr.GeoPoints(
            lat_lon=points,
            radii=rr.Radius.ui_points(4.0),
            class_ids=[ids.get(str(c), 0) for c in observations["traffic_sign"]],
        ),
    )
    if {"camera_lat", "camera_lon"} <= set(observations.columns):
        rays = [
            [[cam_lat, cam_lon], [lat, lon]]
            for cam_lat, cam_lon, (lat, lon) in zip(
                observations["camera_lat"], observations["camera_lon"], points, strict=True
            )
        ]
        rec.log("world/observations/rays", rr.GeoLineStrings(lat_lon=rays, radii=rr.Radius.ui_points(1.0)))


def log_signs(rec: rr.RecordingStream, signs: gpd.GeoDataFrame, ids: Mapping[str, int]) -> None:
    """Fused signs, static; each circle's radius is its accuracy_m (scene units on a map are metres)."""
    if not len(signs):
        return
    accuracy_m = signs["accuracy_m"].astype(float).fillna(5.0) if "accuracy_m" in signs else 5.0
    rec.log(
        "world/signs",
        rr.GeoPoints(
            lat_lon=np.column_stack([signs.geometry.y, signs.geometry.x]),
            radii=np.asarray(accuracy_m, dtype=np.float32).reshape(-1),
            class_ids=[ids.get(str(c), 0) for c in signs["traffic_sign"]],
        ),
        rr.AnyValues(
            traffic_sign=[str(c) for c in signs["traffic_sign"]],
            direction_deg=signs["direction"].astype(float).to_numpy() if "direction" in signs else None,
            n_observations=signs["n_observations"].astype(float).to_numpy()
            if "n_observations" in signs
            else None,
        ),
        static=True,
    )


def log_sensors(rec: rr.RecordingStream, tour: Tour) -> None:
    """Accelerometer norm (what the bump filter reads), speed and GPS accuracy as time series."""
    series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if tour.accelerometer is not None and len(tour.accelerometer):
        acc = tour.accelerometer
        series["sensors/accel/norm"] = (
            acc["time_s"].to_numpy(float),
            np.linalg.norm(acc[["x", "y", "z"]].to_numpy(float), axis=1),
        )
    frames = tour.frames
    series["sensors/speed_mps"] = (frames["time_s"].to_numpy(float), frames["speed_mps"].to_numpy(float))
    series["sensors/gps_accuracy_m"] = (
        frames["time_s"].to_numpy(float),
        frames["gps_accuracy_m"].to_numpy(float),
    )
    for path, (times, values) in series.items():
        ok = np.isfinite(times) & np.isfinite(values)
        if ok.any():
            rec.send_columns(
                path,
                indexes=[rr.TimeColumn(TIMELINE, timestamp=times[ok])],
                columns=rr.Scalars.columns(scalars=values[ok]),
            )


def log_filter_decision(rec: rr.RecordingStream, decisions: pd.DataFrame) -> None:
    """1 = kept, 0 = dropped, plus a text line per kept frame saying why."""
    if not len(decisions):
        return
    times = decisions["time_s"].to_numpy(float)
    rec.send_columns(
        "filter/keep",
        indexes=[rr.TimeColumn(TIMELINE, timestamp=times)],
        columns=rr.Scalars.columns(scalars=decisions["keep"].astype(float).to_numpy()),
    )
    kept = decisions[decisions["keep"].astype(bool)]
    for time_s, file, reasons in zip(kept["time_s"], kept["file"], kept["reasons"].fillna(""), strict=True):
        rec.set_time(TIMELINE, timestamp=float(time_s))
        rec.log("filter/log", rr.TextLog(f"kept {file}: {reasons or 'no reason given'}", level="INFO"))


def blueprint() -> rrb.Blueprint:
    """Default layout: camera with boxes and the map side by side, sensors and filter log below."""
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(origin="camera/image", name="camera"),
                rrb.MapView(origin="world", name="map"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="sensors", name="sensors"),
                rrb.TimeSeriesView(origin="filter", name="filter"),
                rrb.TextLogView(origin="filter", name="why kept"),
            ),
            row_shares=[3, 1],
        ),
        collapse_panels=True,
    )


def write_recording(
    path: Path,
    *,
    tour: Tour,
    decisions: pd.DataFrame,
    detections: pd.DataFrame,
    observations: gpd.GeoDataFrame,
    signs: gpd.GeoDataFrame,
    name: str = "geosigns",
) -> Path:
    """Log everything about one tour into ``path``; the file appears only once it is complete."""
    path = Path(path)
    _check_free_space(path, tour)
    rec = rr.RecordingStream("geosigns")
    with atomic_path(path) as tmp:
        rec.save(tmp, default_blueprint=blueprint())
        try:
            rec.send_recording_name(name)
            _log_tour(rec, tour, decisions, detections, observations, signs)
            rec.flush()
        finally:
            rec.disconnect()  # closes the file, also when logging failed
    return path


RECORDING_MARGIN_B = 16 * 2**20
"""Room a recording needs besides its frames' JPEGs: track, sensors, boxes, blueprint."""


def _check_free_space(path: Path, tour: Tour) -> None:
    """Refuse a recording the disk cannot hold: rerun's file sink, out of space, logs an error and
    then waits forever for its writer (rerun-sdk 0.41, measured on a full tmpfs), so check first."""
    images = tour.root / "images"
    needed_b = RECORDING_MARGIN_B + sum(
        (images / f).stat().st_size for f in tour.frames["file"].astype(str) if (images / f).is_file()
    )
    folder = path.parent
    while not folder.exists():  # atomic_path makes the folder; its disk is the nearest one that exists
        folder = folder.parent
    free_b = shutil.disk_usage(folder).free
    if free_b < needed_b:
        raise GeosignsError(
            f"not enough free space for {path.name} in {path.parent} ({free_b / 2**20:.0f} MiB free, the "
            f"recording needs about {needed_b / 2**20:.0f} MiB: every frame's JPEG); free some space "
            "and run the same command again"
        )


def _log_tour(
    rec: rr.RecordingStream,
    tour: Tour,
    decisions: pd.DataFrame,
    detections: pd.DataFrame,
    observations: gpd.GeoDataFrame,
    signs: gpd.GeoDataFrame,
) -> None:
    codes = [
        *detections["class"].astype(str),
        *observations.get("traffic_sign", []),
        *signs.get("traffic_sign", []),
    ]
    ids = class_ids(codes)
    log_class_labels(rec, ids)
    frames = tour.frames.sort_values("time_s")
    gps = tour.gps if tour.gps is not None and len(tour.gps) >= 2 else frames
    log_track(rec, gps[["lat", "lon"]].dropna().to_numpy(float))
    log_signs(rec, signs, ids)
    log_sensors(rec, tour)
    log_filter_decision(rec, decisions)

    boxes_by_file = dict(tuple(detections.groupby("file"))) if len(detections) else {}
    obs_by_file = dict(tuple(observations.groupby("file"))) if len(observations) else {}
    no_boxes = detections.iloc[0:0]
    camera_logged, shown = False, False
    columns = [frames[c].to_numpy() for c in ("time_s", "lat", "lon")]
    for file, time_s, lat, lon in zip(frames["file"].astype(str), *columns, strict=True):
        if np.isfinite(lat) and np.isfinite(lon):
            log_position(rec, float(time_s), float(lat), float(lon))
        image = tour.root / "images" / file
        try:
            jpeg = image.read_bytes()
        except OSError:
            continue  # ingest already reported unreadable frames
        if not camera_logged:
            size = _image_size(tour.camera, jpeg)
            if size is not None:
                log_camera(rec, tour.camera, *size)
            camera_logged = True
        log_frame(rec, float(time_s), jpeg)
        boxes = boxes_by_file.get(file, no_boxes)
        log_detections(rec, float(time_s), boxes, ids, box_fates(boxes, obs_by_file.get(file)))
        if file in obs_by_file:
            log_observations(rec, float(time_s), obs_by_file[file], ids)
            shown = True
        elif shown:  # clear the frame before's
            log_observations(rec, float(time_s), observations.iloc[0:0], ids)
            shown = False


def _image_size(camera: Camera, jpeg: bytes) -> tuple[int, int] | None:
    """From the camera record, else from the first frame (decoded once, only for its size)."""
    if camera.image_width_px and camera.image_height_px:
        return int(camera.image_width_px), int(camera.image_height_px)
    import cv2

    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
    return (int(image.shape[1]), int(image.shape[0])) if image is not None else None
