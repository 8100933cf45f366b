import xml.etree.ElementTree as ET
from pathlib import Path

import geopandas as gpd
import pytest
from export_tables import Tables
from shapely.geometry import Point

from geosigns.catalogue import load_catalogue
from geosigns.export.osm import osm_traffic_sign, suggested_relation_tags, suggested_way_tags, write_osm


def _tags(node: ET.Element) -> dict[str, str]:
    return {t.get("k", ""): t.get("v", "") for t in node.findall("tag")}


def test_josm_file_blocks_upload_and_has_one_new_node_per_sign(tables: Tables, tmp_path: Path) -> None:
    path = write_osm(tables.signs, tmp_path / "signs.osm", load_catalogue())
    root = ET.parse(path).getroot()
    assert root.tag == "osm" and root.get("version") == "0.6"
    assert root.get("upload") == "never"
    assert root.get("generator", "").startswith("geosigns ")
    nodes = root.findall("node")
    assert [n.get("id") for n in nodes] == ["-1", "-2"]
    assert nodes[0].get("lat") == "52.5001100" and nodes[0].get("lon") == "13.4000200"
    first, second = (_tags(n) for n in nodes)
    assert first["traffic_sign"] == "DE:240" and first["direction"] == "180"
    assert second["traffic_sign"] == "DE:239,1022-10" and second["direction"] == "0"
    assert first["source"] == "geosigns"
    assert "±2 m" in first["fixme"] and "2×" in first["fixme"]


def test_way_tags_go_into_the_note_not_onto_the_node(tables: Tables, tmp_path: Path) -> None:
    root = ET.parse(write_osm(tables.signs, tmp_path / "s.osm", load_catalogue())).getroot()
    first, second = (_tags(n) for n in root.findall("node"))
    assert "highway" not in first and "bicycle" not in first
    assert "highway=path" in first["note"] and "segregated=no" in first["note"]
    assert "highway=footway" in second["note"] and "bicycle=yes" in second["note"]


def test_no_catalogue_means_no_note_and_no_signs_means_an_empty_file(tables: Tables, tmp_path: Path) -> None:
    root = ET.parse(write_osm(tables.signs, tmp_path / "s.osm")).getroot()
    assert all("note" not in _tags(n) for n in root.findall("node"))
    empty = gpd.GeoDataFrame({"traffic_sign": [], "direction": []}, geometry=[], crs="EPSG:4326")
    root = ET.parse(write_osm(empty, tmp_path / "e.osm")).getroot()
    assert root.findall("node") == [] and root.get("upload") == "never"


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("DE:240", "DE:240"),
        ("DE:239,DE:1022-10", "DE:239,1022-10"),
        ("DE:239,1022-10", "DE:239,1022-10"),
        ("17", "17"),
        (" DE:240 , DE:1000-32", "DE:240,1000-32"),
    ],
)
def test_traffic_sign_value_writes_the_country_once(value: str, expected: str) -> None:
    assert osm_traffic_sign(value) == expected


def test_suggested_tags_of_main_sign_and_plate_in_order() -> None:
    tags = suggested_way_tags("DE:239,1022-10", load_catalogue())
    assert tags == ["highway=footway", "bicycle=yes"]
    assert suggested_way_tags("DE:999", load_catalogue()) == []


def test_a_no_entry_sign_suggests_a_relation_not_way_tags(tmp_path: Path) -> None:
    """DE:267's tags are a restriction relation's: the note had offered them as the way's tags."""
    catalogue = load_catalogue()
    assert suggested_way_tags("DE:267", catalogue) == []
    assert suggested_relation_tags("DE:267", catalogue) == ["type=restriction", "restriction=no_entry"]
    assert suggested_relation_tags("DE:239,1022-10", catalogue) == []
    signs = gpd.GeoDataFrame(
        {"traffic_sign": ["DE:267", "DE:239,1022-10"], "direction": [90.0, 0.0]},
        geometry=[Point(13.4, 52.5), Point(13.41, 52.5)],
        crs="EPSG:4326",
    )
    root = ET.parse(write_osm(signs, tmp_path / "s.osm", catalogue)).getroot()
    notes = [n.find("tag[@k='note']").get("v") for n in root.findall("node")]  # type: ignore[union-attr]
    assert notes == [
        "suggested tags for a relation this sign implies: type=restriction; restriction=no_entry",
        "suggested tags for the way this sign applies to: highway=footway; bicycle=yes",
    ]
