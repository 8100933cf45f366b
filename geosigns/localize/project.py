"""Single-view localization (paper IV): one detection box + the frame's pose → one observation.

The paper's model: relative heading Δt_h = α_aov·(b_x/i_w − 0.5), distance t_d = f·t_w·i_w/(b_w·s_w),
bearing t_h = i_h + Δt_h, and a step of t_d along t_h from the camera. We express f/s_w through the
horizontal angle of view, f/s_w = 1/(2·tan(hfov/2)), so only ``Camera.hfov_deg`` is needed.

Two projection models:

``pinhole`` (default)
    The exact rectilinear-camera form: Δt_h = atan((b_x/i_w − 0.5)·2·tan(hfov/2)), and t_d is the
    *depth* along the optical axis, so the ground range is t_d / cos Δt_h. The depth comes from the
    box side that is less shrunk relative to the sign's size: a sign turned away from the rider (seen
    obliquely, beyond a bend) has a narrower box but not a lower one. The width is first multiplied
    by cos Δt_h: a vertical sign off-axis and turned *toward* the camera shows up to 1 / cos Δt_h of
    its straight-on width (the near edge is closer), where its height stays f·t_h/depth — read raw,
    the width won on such boxes and put true boxes 1.4 % short on average, 0.6 % with the factor
    (scratch, the tours benchmark's true boxes). Phone cameras are
    rectilinear; for a 60° lens the linear form is off by up to 1.1° (at 28 % of the width from
    the centre) and the depth-as-range shortcut is 4 % short at 16° off-axis, 15 % at the edge.
    Both errors are systematic (alike for every sighting of a sign), so fusion cannot average
    them away.
``paper``
    The paper's formulas verbatim, kept to reproduce its numbers.
"""

from __future__ import annotations

import logging
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
from pyproj import Geod

from geosigns.catalogue import Catalogue
from geosigns.errors import GeosignsError
from geosigns.geometry import focal_length_px
from geosigns.records import CRS, DETECTION_COLUMNS, Camera

log = logging.getLogger(__name__)

GEOD = Geod(ellps="WGS84")
PROJECTIONS = ("pinhole", "paper")

OBSERVATION_COLUMNS = (
    "file",
    "traffic_sign",
    "score",
    "distance_m",
    "above_camera_m",
    "bearing_deg",
    "camera_lat",
    "camera_lon",
    "camera_heading_deg",
    "gps_accuracy_m",
    "time_s",
    "x1",
    "y1",
    "x2",
    "y2",
)


def relative_bearing_deg(
    x_center_px: np.ndarray, image_width_px: float, hfov_deg: float, projection: str = "pinhole"
) -> np.ndarray:
    """Angle between the camera axis and the ray to the box centre (positive = to the right)."""
    offset = np.asarray(x_center_px, dtype=float) / image_width_px - 0.5
    if projection == "paper":
        return hfov_deg * offset
    return np.degrees(np.arctan(2.0 * offset * np.tan(np.radians(hfov_deg) / 2.0)))


def distance_from_size_m(
    box_size_px: np.ndarray,
    sign_size_m: np.ndarray,
    image_width_px: float,
    hfov_deg: float,
    relative_bearing: np.ndarray | None = None,
) -> np.ndarray:
    """Pinhole distance t_w·i_w/(b_w·2·tan(hfov/2)); divided by cos(Δt_h) when a bearing is given.

    Without ``relative_bearing`` this is the paper's t_d (the depth along the camera axis); with it,
    the ground range. Works for any sign dimension whose box extent is given (width or height).
    """
    focal_px = focal_length_px(hfov_deg, image_width_px)
    depth_m = focal_px * np.asarray(sign_size_m, dtype=float) / np.asarray(box_size_px, dtype=float)
    if relative_bearing is None:
        return depth_m
    return depth_m / np.cos(np.radians(relative_bearing))


def depth_along_axis_m(
    distance_m: np.ndarray, relative_bearing_deg: np.ndarray, projection: str
) -> np.ndarray:
    """A sighting's depth along the camera axis from its ground range; the paper's range *is* its depth
    (its depth-as-range shortcut)."""
    distance = np.asarray(distance_m, dtype=float)
    return distance if projection == "paper" else distance * np.cos(np.radians(relative_bearing_deg))


def above_camera_height_m(y_center_px: np.ndarray, depth_m: np.ndarray, camera: Camera) -> np.ndarray:
    """How far the box centre lies above the camera at the sign's depth, the camera held level (NaN
    where the image height is unknown): fusion corrects it by the tour's pitch and drops signs that
    would hang below the road or in the sky (``height.sign_heights``)."""
    if not camera.image_width_px or not camera.image_height_px:
        return np.full(len(depth_m), np.nan)
    focal_px = focal_length_px(camera.hfov_deg, camera.image_width_px)
    offset_px = camera.image_height_px / 2.0 - np.asarray(y_center_px, dtype=float)
    return np.asarray(depth_m, dtype=float) * offset_px / focal_px


def read_detections(path: Path, catalogue: Catalogue) -> pd.DataFrame:
    """Read a detections CSV (``file,class,score,x1,y1,x2,y2``) and check it against the catalogue."""
    try:
        df = pd.read_csv(path, dtype=str)  # numbers are checked per cell by check_detections
    except FileNotFoundError as exc:
        raise GeosignsError(f"detections file {path} does not exist") from exc
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise GeosignsError(
            f"{path} is not a detections CSV ({exc}); expected columns {','.join(DETECTION_COLUMNS)}"
        ) from exc
    df.columns = [str(c).strip().lower() for c in df.columns]  # as the tour's CSVs: FILE,Class also reads
    return check_detections(df, catalogue, source=str(path))


MAX_SCORE = 1.2
"""The highest score a box may have: a probability plus the parts bonus (``detect.boxes.PART_BONUS``)."""


def check_detections(df: pd.DataFrame, catalogue: Catalogue, source: str = "detections") -> pd.DataFrame:
    """Validate columns, numbers and classes; returns a copy with numeric box columns."""
    missing = [c for c in DETECTION_COLUMNS if c not in df.columns]
    if missing:
        raise GeosignsError(
            f"{source} lacks column(s) {', '.join(missing)}; expected {','.join(DETECTION_COLUMNS)}"
        )
    out = df.loc[:, list(DETECTION_COLUMNS)].copy()
    numeric = ["score", "x1", "y1", "x2", "y2"]
    values = out[numeric].apply(pd.to_numeric, errors="coerce").astype(float)
    bad = ~np.isfinite(values).all(axis=1) | (values["x2"] <= values["x1"]) | (values["y2"] <= values["y1"])
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0]) + 2  # +1 header, +1 one-based
        raise GeosignsError(
            f"{source} line {row}: score/x1/y1/x2/y2 must be finite numbers with x2 > x1 and y2 > y1"
        )
    no_class = out["class"].isna() | (out["class"].astype(str).str.strip() == "")
    if no_class.any():
        row = int(np.flatnonzero(no_class.to_numpy())[0]) + 2
        raise GeosignsError(f"{source} line {row}: the class is empty; each box needs its sign's code")
    off_scale = ~values["score"].between(0.0, MAX_SCORE)
    if off_scale.any():  # another detector's percentages would pass every score threshold
        row = int(np.flatnonzero(off_scale.to_numpy())[0]) + 2
        raise GeosignsError(
            f"{source} line {row}: score {values['score'].iloc[row - 2]:g} is not in [0, {MAX_SCORE:g}] "
            "(a detector's probability, plus its parts bonus); rescale the scores"
        )
    no_file = out["file"].isna() | (out["file"].astype(str).str.strip() == "")
    if no_file.any():
        row = int(np.flatnonzero(no_file.to_numpy())[0]) + 2
        raise GeosignsError(f"{source} line {row}: the file is empty; each box needs the frame it is on")
    out[numeric] = values
    out["class"] = out["class"].astype(str)
    unknown = sorted(set(out["class"]) - set(catalogue.codes))
    if unknown:
        raise GeosignsError(
            f"{source} has class(es) {', '.join(unknown)} that are not in the sign catalogue "
            f"(known: {', '.join(catalogue.codes)}); use the catalogue the detector was trained with"
        )
    return out


def _outside_frame(detections: pd.DataFrame, camera: Camera) -> pd.Series:
    """Boxes no camera of this size can show: half a frame beyond its edges or more (a detector's box
    may overhang the edge a little; one far beyond it ranges its sign to nothing)."""
    width = float(camera.image_width_px or np.inf)
    height = float(camera.image_height_px or np.inf)  # unknown: a portrait frame is taller than wide
    return (
        (detections["x1"] < -width / 2)
        | (detections["x2"] > 1.5 * width)
        | (detections["y1"] < -height / 2)
        | (detections["y2"] > 1.5 * height)
    )


def gps_accuracy_threshold_m(frames: pd.DataFrame, max_gps_accuracy_m: float | None) -> float | None:
    """The GPS filter's threshold: the configured one, else the tour's mean accuracy (the paper's)."""
    if max_gps_accuracy_m is not None:
        return max_gps_accuracy_m
    accuracy = frames["gps_accuracy_m"].dropna()
    return float(accuracy.mean()) if len(accuracy) else None


def filter_by_gps_accuracy(observations: gpd.GeoDataFrame, threshold_m: float | None) -> gpd.GeoDataFrame:
    """Drop observations taken with a worse GPS fix than ``threshold_m``; unknown accuracy is kept."""
    if threshold_m is None:
        return observations
    keep = ~(observations["gps_accuracy_m"] > threshold_m)
    log.info(
        "GPS filter: %d of %d observations have accuracy worse than %.2f m and are dropped",
        int((~keep).sum()),
        len(observations),
        threshold_m,
    )
    return observations.loc[keep].reset_index(drop=True)


def project_detections(
    frames: pd.DataFrame,
    detections: pd.DataFrame,
    catalogue: Catalogue,
    camera: Camera,
    projection: str = "pinhole",
) -> gpd.GeoDataFrame:
    """One observation per detection whose frame is known: the single-view sign position (EPSG:4326).

    Detections of files the tour does not have are skipped with a warning (a CSV from another tour,
    or frames that ingest could not read).
    """
    if projection not in PROJECTIONS:
        raise GeosignsError(f"unknown projection {projection!r}; use one of {', '.join(PROJECTIONS)}")
    if not camera.image_width_px:
        raise GeosignsError("the camera's image width is unknown; set [camera] image_width_px in tour.toml")
    frame_cols = ["file", "time_s", "lat", "lon", "heading_deg", "gps_accuracy_m"]
    joined = detections.merge(frames[frame_cols], on="file", how="left", validate="many_to_one")
    unknown = joined["lat"].isna() | joined["heading_deg"].isna()
    if unknown.any():
        files = sorted(set(joined.loc[unknown, "file"]))
        log.warning(
            "skipped %d detection(s) in %d file(s) the tour has no position or heading for: %s%s",
            int(unknown.sum()),
            len(files),
            ", ".join(files[:5]),
            " ..." if len(files) > 5 else "",
        )
        joined = joined.loc[~unknown].reset_index(drop=True)
    outside = _outside_frame(joined, camera)
    if outside.any():
        log.warning(
            "skipped %d detection(s) whose box lies outside the %s px frame (first: %s); a detections "
            "CSV of frames of another size?",
            int(outside.sum()),
            f"{camera.image_width_px}×{camera.image_height_px or '?'}",
            joined.loc[outside, "file"].iloc[0],
        )
        joined = joined.loc[~outside].reset_index(drop=True)

    width_m = joined["class"].map({s.code: s.width_m for s in catalogue.signs}).to_numpy(dtype=float)
    height_m = (
        joined["class"].map({s.code: s.height_mm / 1000 for s in catalogue.signs}).to_numpy(dtype=float)
    )
    x_center_px = (joined["x1"].to_numpy() + joined["x2"].to_numpy()) / 2.0
    box_width_px = (joined["x2"] - joined["x1"]).to_numpy(dtype=float)
    box_height_px = (joined["y2"] - joined["y1"]).to_numpy(dtype=float)
    rel_deg = relative_bearing_deg(x_center_px, camera.image_width_px, camera.hfov_deg, projection)
    if projection == "paper":
        distance_m = distance_from_size_m(box_width_px, width_m, camera.image_width_px, camera.hfov_deg)
    else:
        # a sign turned away from the camera looks narrower but not lower: take the less shrunk side,
        # the width at most what a sign turned toward the camera shows (module docstring)
        width_seen_px = box_width_px * np.cos(np.radians(rel_deg))
        use_height = box_height_px / height_m >= width_seen_px / width_m
        distance_m = distance_from_size_m(
            np.where(use_height, box_height_px, width_seen_px),
            np.where(use_height, height_m, width_m),
            camera.image_width_px,
            camera.hfov_deg,
            relative_bearing=rel_deg,
        )
    bearing_deg = np.mod(joined["heading_deg"].to_numpy(dtype=float) + rel_deg, 360.0)
    depth_m = depth_along_axis_m(distance_m, rel_deg, projection)
    above_camera_m = above_camera_height_m(
        (joined["y1"].to_numpy(dtype=float) + joined["y2"].to_numpy(dtype=float)) / 2.0, depth_m, camera
    )
    lon, lat, _ = GEOD.fwd(joined["lon"].to_numpy(), joined["lat"].to_numpy(), bearing_deg, distance_m)

    obs = pd.DataFrame(
        {
            "file": joined["file"],
            "traffic_sign": joined["class"],
            "score": joined["score"].astype(float),
            "distance_m": distance_m,
            "above_camera_m": above_camera_m,
            "bearing_deg": bearing_deg,
            "camera_lat": joined["lat"].astype(float),
            "camera_lon": joined["lon"].astype(float),
            "camera_heading_deg": joined["heading_deg"].astype(float),
            "gps_accuracy_m": joined["gps_accuracy_m"].astype(float),
            "time_s": joined["time_s"].astype(float),
            "x1": joined["x1"],
            "y1": joined["y1"],
            "x2": joined["x2"],
            "y2": joined["y2"],
        },
        columns=list(OBSERVATION_COLUMNS),
    )
    return gpd.GeoDataFrame(obs, geometry=gpd.points_from_xy(np.asarray(lon), np.asarray(lat)), crs=CRS)


def geodesic_distance_m(lat1: np.ndarray, lon1: np.ndarray, lat2: np.ndarray, lon2: np.ndarray) -> np.ndarray:
    """Ellipsoidal distance (the paper used haversine, ~0.3 % off); for evaluation and gating."""
    lo1, la1, lo2, la2 = (
        np.ascontiguousarray(a, dtype=float) for a in np.broadcast_arrays(lon1, lat1, lon2, lat2)
    )
    _, _, dist = GEOD.inv(lo1, la1, lo2, la2)
    return np.asarray(dist, dtype=float)
