"""GeoPackage output: one file, several layers, for QGIS and JOSM's imagery/overlay workflows.

The whole package is written to a temporary file beside the target and renamed into place, so a
crash never leaves a GeoPackage with only some of its layers (GeoPackage is a SQLite file; a partly
written one would open and look valid).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from geosigns.atomic import atomic_path
from geosigns.records import CRS

if TYPE_CHECKING:
    import geopandas as gpd

#: Geometry type per known layer; an empty layer still gets the right type so QGIS styles it.
LAYER_GEOMETRY = {"signs": "Point", "observations": "Point", "track": "LineString", "frames": "Point"}


def write_gpkg(path: Path, layers: Mapping[str, gpd.GeoDataFrame]) -> Path:
    """Write ``layers`` (name → GeoDataFrame) into one GeoPackage at ``path``, replacing it atomically."""
    import pyogrio

    path = Path(path)
    with atomic_path(path) as tmp:
        for name, gdf in layers.items():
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
            )
    return path


def _plain_columns(gdf: gpd.GeoDataFrame) -> gpd.GeoDataFrame:
    """GeoPackage columns hold scalars: join list/tuple cells (e.g. observation files) with ';'."""
    out = gdf.copy()
    for col in out.columns:
        if col == out.geometry.name or out[col].dtype != object:
            continue
        if out[col].map(lambda v: isinstance(v, list | tuple)).any():
            out[col] = out[col].map(lambda v: ";".join(map(str, v)) if isinstance(v, list | tuple) else v)
    return out
