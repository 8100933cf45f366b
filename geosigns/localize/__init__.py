"""Localization: detections → single-view observations → fused signs (paper IV + fusion)."""

from __future__ import annotations

import geopandas as gpd
import pandas as pd

from geosigns.catalogue import Catalogue
from geosigns.config import LocalizeConfig
from geosigns.localize.fuse import fuse, fusion_counts
from geosigns.localize.project import (
    check_detections,
    filter_by_gps_accuracy,
    gps_accuracy_threshold_m,
    project_detections,
)
from geosigns.records import Tour

__all__ = ["fuse", "fusion_counts", "localize", "project_tour"]


def project_tour(
    tour: Tour, detections: pd.DataFrame, catalogue: Catalogue, cfg: LocalizeConfig
) -> gpd.GeoDataFrame:
    """Single-view observations of one tour, with the distance cut and (if enabled) the GPS filter."""
    obs = project_detections(
        tour.frames, check_detections(detections, catalogue), catalogue, tour.camera, cfg.projection
    )
    obs = obs.loc[obs["distance_m"] <= cfg.max_distance_m].reset_index(drop=True)
    if cfg.gps_filter:
        obs = filter_by_gps_accuracy(obs, gps_accuracy_threshold_m(tour.frames, cfg.max_gps_accuracy_m))
    obs["tour"] = tour.root.name
    return obs


def localize(
    tour: Tour, detections: pd.DataFrame, catalogue: Catalogue, cfg: LocalizeConfig
) -> tuple[gpd.GeoDataFrame, gpd.GeoDataFrame]:
    """(observations with ``sign_id``, fused signs) of one tour, both EPSG:4326.

    To fuse several tours of one area, concatenate their :func:`project_tour` outputs and call
    :func:`fuse`.
    """
    return fuse(project_tour(tour, detections, catalogue, cfg), catalogue, cfg)
