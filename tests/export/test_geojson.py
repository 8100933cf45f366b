import json
import os
from pathlib import Path

import geopandas as gpd
import pytest
from shapely.geometry import Point

from geosigns.export.geojson import read_geojson, write_geojson


def test_geojson_is_rfc7946_and_roundtrips(tmp_path: Path) -> None:
    gdf = gpd.GeoDataFrame(
        {"traffic_sign": ["DE:240"], "accuracy_m": [2.5]}, geometry=[Point(13.4, 52.5)], crs="EPSG:4326"
    )
    path = write_geojson(gdf, tmp_path / "signs.geojson")
    doc = json.loads(path.read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc
    assert doc["features"][0]["geometry"]["coordinates"] == [13.4, 52.5]
    back = read_geojson(path)
    assert back.loc[0, "traffic_sign"] == "DE:240"


def test_empty_layer_is_an_empty_collection(tmp_path: Path) -> None:
    gdf = gpd.GeoDataFrame({"traffic_sign": []}, geometry=[], crs="EPSG:4326")
    doc = json.loads(write_geojson(gdf, tmp_path / "e.geojson").read_text())
    assert doc["features"] == []


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o077])
def test_geojson_gets_normal_permissions(tmp_path: Path, umask: int) -> None:
    # atomic_path lets the writer create the file, so it gets 0o666 less the user's umask, as open() gives,
    # not mkstemp's 0600
    gdf = gpd.GeoDataFrame({"a": [1]}, geometry=[Point(0, 0)], crs="EPSG:4326")
    old = os.umask(umask)
    try:
        path = write_geojson(gdf, tmp_path / "p.geojson")
    finally:
        os.umask(old)
    mode = path.stat().st_mode & 0o777
    assert mode == 0o666 & ~umask, f"{oct(mode)}, not the umask's {oct(0o666 & ~umask)}"
