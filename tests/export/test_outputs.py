from pathlib import Path

import geopandas as gpd
import pyogrio
from export_tables import Tables, make_tables

from geosigns.catalogue import load_catalogue
from geosigns.export import TourRun, write_outputs


def test_one_tour_gets_gpkg_osm_and_recording(tables: Tables, tmp_path: Path) -> None:
    run = TourRun(tables.tour, tables.decisions, tables.detections)
    out = tmp_path / "out"
    written = write_outputs(out, {"ride": run}, tables.signs, tables.observations, load_catalogue())
    assert sorted(written) == ["gpkg", "osm", "rrd"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["signs.gpkg", "signs.osm", "tour.rrd"]
    assert written["rrd"].read_bytes()[:3] == b"RRF"


def test_several_tours_share_one_package_without_recording(tables: Tables, tmp_path: Path) -> None:
    other = make_tables(tmp_path / "other")
    runs = {
        "a": TourRun(tables.tour, tables.decisions, tables.detections),
        "b": TourRun(other.tour, other.decisions, other.detections),
    }
    written = write_outputs(tmp_path / "out", runs, tables.signs, tables.observations)
    assert "rrd" not in written  # a recording is per tour
    assert "rrd" not in write_outputs(
        tmp_path / "one", {"a": runs["a"]}, tables.signs, tables.observations, fused=True
    )
    track = gpd.read_file(written["gpkg"], layer="track")
    frames = gpd.read_file(written["gpkg"], layer="frames")
    assert list(track["tour"]) == ["a", "b"]
    assert frames["tour"].value_counts().to_dict() == {"a": 6, "b": 6}
    assert len(pyogrio.list_layers(written["gpkg"])) == 4
