"""A tour's observations as arrays in a local metric plane, and the box relations grouping asks about.

The plane is azimuthal equidistant, centred on the data (``geometry.local_transformer``); every
step of fusion works on :class:`Sightings`, in the order of the observations frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import geopandas as gpd
import numpy as np
import pandas as pd
from pyproj import Transformer

from geosigns.catalogue import Catalogue
from geosigns.config import LocalizeConfig
from geosigns.geometry import RADIUS_68_PER_SIGMA
from geosigns.localize.project import depth_along_axis_m


@dataclass(frozen=True)
class Sightings:
    """Observation arrays in the local plane, in the order of the observations frame."""

    camera_xy: np.ndarray  # (n, 2) metres
    point_xy: np.ndarray  # (n, 2) single-view sign positions
    distance_m: np.ndarray
    heading_deg: np.ndarray
    ray_deg: np.ndarray  # bearing from the camera to the single-view point
    gps_sigma_m: np.ndarray  # per-axis standard deviation
    time_s: np.ndarray
    tour: np.ndarray  # integer codes
    file: np.ndarray  # integer codes (tour-qualified)
    box_xyxy: np.ndarray  # (n, 4)
    class_code: np.ndarray  # integer codes into ``classes``
    classes: tuple[str, ...]
    tour_names: tuple[str, ...]  # what ``tour`` codes ("" without a tour column)
    depth_m: np.ndarray  # along the camera axis
    above_camera_m: np.ndarray  # the box centre's height above a level camera (NaN: unknown)
    # multipliers on the configured perpendicular-miss and distance noise (ray_noise_check)
    ray_factors: tuple[float, float] = (1.0, 1.0)


NESTED_INSIDE = 0.8
"""A box with this fraction of its area inside another's lies inside it (as ``detect.boxes.PART_INSIDE``)."""


def to_sightings(observations: gpd.GeoDataFrame, transformer: Transformer, cfg: LocalizeConfig) -> Sightings:
    cam_x, cam_y = transformer.transform(
        observations["camera_lon"].to_numpy(), observations["camera_lat"].to_numpy()
    )
    pt_x, pt_y = transformer.transform(observations.geometry.x.to_numpy(), observations.geometry.y.to_numpy())
    tours = (
        observations["tour"].astype(str)
        if "tour" in observations
        else pd.Series("", index=observations.index)
    )
    accuracy = observations["gps_accuracy_m"].to_numpy(dtype=float)
    # unknown where not a positive finite number (ingest masks these; observations may come from a file)
    accuracy = np.where(np.isfinite(accuracy) & (accuracy > 0), accuracy, cfg.default_gps_accuracy_m)
    class_code, classes = pd.factorize(observations["traffic_sign"])
    tour_code, tour_names = pd.factorize(tours)
    bearing_deg = observations["bearing_deg"].to_numpy(dtype=float)
    rel_deg = bearing_deg - observations["camera_heading_deg"].to_numpy(dtype=float)
    above = (
        observations["above_camera_m"].to_numpy(dtype=float)
        if "above_camera_m" in observations
        else np.full(len(observations), np.nan)  # observations written before it was measured
    )
    return Sightings(
        camera_xy=np.column_stack([cam_x, cam_y]),
        point_xy=np.column_stack([pt_x, pt_y]),
        distance_m=np.hypot(pt_x - cam_x, pt_y - cam_y),
        heading_deg=observations["camera_heading_deg"].to_numpy(dtype=float),
        ray_deg=bearing_deg,
        gps_sigma_m=accuracy / RADIUS_68_PER_SIGMA,
        time_s=observations["time_s"].to_numpy(dtype=float),
        tour=tour_code,
        file=pd.factorize(tours + "/" + observations["file"].astype(str))[0],
        box_xyxy=observations[["x1", "y1", "x2", "y2"]].to_numpy(dtype=float),
        class_code=class_code,
        classes=tuple(classes),
        tour_names=tuple(str(name) for name in tour_names),
        depth_m=depth_along_axis_m(observations["distance_m"].to_numpy(dtype=float), rel_deg, cfg.projection),
        above_camera_m=above,
    )


def compatible_classes(catalogue: Catalogue, classes: tuple[str, ...], symmetric: bool = True) -> np.ndarray:
    """Boolean matrix: may sightings of class i and class j be one physical sign?

    Yes if equal or one is a part of the other; with ``symmetric=False`` only if i is j or a part of j
    (a detector sees the bicycle of a DE:240 as DE:237, not a pedestrian in a DE:237).
    """
    known = set(catalogue.codes)
    parts = {c: set(catalogue[c].parts) if c in known else set() for c in classes}
    return np.array(
        [[a == b or a in parts[b] or (symmetric and b in parts[a]) for b in classes] for a in classes],
        dtype=bool,
    )


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    inter = _box_intersection(a, b)
    return inter / (_box_area(a) + _box_area(b) - inter)


def _box_intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    h = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    return w * h


def _box_area(z: np.ndarray) -> np.ndarray:
    return (z[:, 2] - z[:, 0]) * (z[:, 3] - z[:, 1])


def are_nested(s: Sightings, i: np.ndarray, j: np.ndarray, compatible: np.ndarray) -> np.ndarray:
    """Sightings i and j are one sign seen as a composite and its part in one frame: same file, classes
    a part and its sign, one box inside the other (the pictogram inside DE:244.1, or a DE:244.1 box
    around a DE:237 with a rim of background)."""
    inter = _box_intersection(s.box_xyxy[i], s.box_xyxy[j])
    smaller = np.minimum(_box_area(s.box_xyxy[i]), _box_area(s.box_xyxy[j]))
    inside = inter > NESTED_INSIDE * np.where(smaller > 0, smaller, np.inf)
    related = (s.class_code[i] != s.class_code[j]) & compatible[s.class_code[i], s.class_code[j]]
    return (s.file[i] == s.file[j]) & related & inside


def find_nested_pairs(s: Sightings, compatible: np.ndarray) -> np.ndarray:
    """(P, 2) indices of the sighting pairs nested in their frame (:func:`are_nested`), frame by frame."""
    order = np.argsort(s.file, kind="stable")
    found = []
    for idx in np.split(order, np.flatnonzero(np.diff(s.file[order])) + 1):
        upper, lower = np.triu_indices(len(idx), k=1)
        ii, jj = idx[upper], idx[lower]
        found.append(np.column_stack([ii, jj])[are_nested(s, ii, jj, compatible)])
    return np.concatenate(found) if found else np.zeros((0, 2), dtype=int)
