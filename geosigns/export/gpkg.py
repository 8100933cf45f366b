"""GeoPackage output: one file, several layers, for QGIS and JOSM's imagery/overlay workflows.

The whole package is written to a temporary file beside the target and renamed into place, so a
crash never leaves a GeoPackage with only some of its layers (GeoPackage is a SQLite file; a partly
written one would open and look valid).

The file is GeoPackage 1.2 (GDAL's ``VERSION`` creation option): GDAL ≥ 3.7 writes 1.4 by default,
which GDAL 3.6 (Debian 12, the QGIS LTR of that era) opens with "may only be partially supported";
nothing written here needs 1.3/1.4. The SQLite header then says ``application_id`` 0x47504B47 ("GPKG")
and ``user_version`` 10200.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from geosigns.atomic import atomic_path
from geosigns.records import CRS

if TYPE_CHECKING:
    import geopandas as gpd

log = logging.getLogger(__name__)

#: Geometry type per known layer; an empty layer still gets the right type so QGIS styles it.
LAYER_GEOMETRY = {
    "signs": "Point",
    "observations": "Point",
    "track": "LineString",
    "frames": "Point",
    "review": "Point",
}
TIME_COLUMNS = frozenset({"first_seen", "last_seen", "start_time", "end_time", "time"})
"""ISO 8601 UTC text in the records, DateTime fields in the GeoPackage: what QGIS's temporal controller
and date filters need (GeoPackage stores DateTime as the same ISO text, declared as such)."""
GPKG_VERSION = "1.2"
GPKG_USER_VERSION = 10200  # PRAGMA user_version of a GeoPackage 1.2 file


def write_gpkg(path: Path, layers: Mapping[str, gpd.GeoDataFrame]) -> Path:
    """Write ``layers`` (name → GeoDataFrame) into one GeoPackage at ``path``, replacing it atomically."""
    import pyogrio

    path = Path(path)
    with atomic_path(path) as tmp:
        for i, (name, gdf) in enumerate(layers.items()):
            out = _plain_columns(gdf.to_crs(CRS) if gdf.crs is not None and gdf.crs != CRS else gdf)
            if out.crs is None:
                out = out.set_crs(CRS)
            pyogrio.write_dataframe(
                out,
                tmp,
                layer=name,
                driver="GPKG",
                geometry_type=LAYER_GEOMETRY.get(name),
                promote_to_multi=False,
                dataset_options={"VERSION": GPKG_VERSION} if i == 0 else None,
            )
    return path


def _plain_columns(gdf: gpd.GeoDataFrame) -> gpd.GeoDataFrame:
    """GeoPackage columns hold scalars: join list cells (e.g. a sign's frames) with ';'; times become
    DateTime (:data:`TIME_COLUMNS`; a column with text that is not a time stays text).

    Lists read back from GeoJSON arrive as numpy arrays; they are joined the same way."""
    out = gdf.copy()
    listy = list | tuple | np.ndarray
    for col in out.columns:
        if col in TIME_COLUMNS and pd.api.types.is_string_dtype(out[col]):
            try:
                out[col] = pd.to_datetime(out[col], utc=True, format="ISO8601")
            except (ValueError, TypeError):
                log.warning("GeoPackage: column %s is not ISO 8601 times; written as text", col)
        if col == out.geometry.name or out[col].dtype != object:
            continue
        if out[col].map(lambda v: isinstance(v, listy)).any():
            out[col] = out[col].map(lambda v: ";".join(map(str, v)) if isinstance(v, listy) else v)
    return out
