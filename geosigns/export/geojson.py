"""GeoJSON layers (RFC 7946: WGS84 lon/lat, no CRS member), written atomically."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from geosigns.atomic import atomic_path
from geosigns.records import CRS

if TYPE_CHECKING:
    import geopandas as gpd


def write_geojson(gdf: gpd.GeoDataFrame, path: Path) -> Path:
    """Write ``gdf`` as an RFC 7946 FeatureCollection; an empty frame gives an empty collection."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if gdf.crs is not None and gdf.crs != CRS:
        gdf = gdf.to_crs(CRS)
    text = gdf.to_json(na="null", show_bbox=False, drop_id=True, to_wgs84=False)
    collection = json.loads(text)
    collection.pop("crs", None)
    with atomic_path(path) as tmp, tmp.open("w", encoding="utf-8") as fh:
        json.dump(collection, fh, ensure_ascii=False, indent=1)
        fh.write("\n")
    return path


def read_geojson(path: Path) -> gpd.GeoDataFrame:
    import geopandas as gpd

    return gpd.read_file(path, engine="pyogrio").set_crs(CRS, allow_override=True)
