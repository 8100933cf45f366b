from pathlib import Path

import geopandas as gpd
import pandas as pd
import pyogrio
import pytest
from export_tables import Tables
from shapely.geometry import Point

from geosigns.export import gpkg
from geosigns.export.gpkg import write_gpkg
from geosigns.export.layers import frames_layer, track_layer


def _layers(t: Tables) -> dict[str, gpd.GeoDataFrame]:
    return {
        "signs": t.signs,
        "observations": t.observations,
        "track": track_layer({"ride": t.tour}),
        "frames": frames_layer({"ride": t.tour}, {"ride": t.decisions}, {"ride": t.detections}),
    }


def test_four_layers_in_wgs84_with_their_geometry_types(tables: Tables, tmp_path: Path) -> None:
    path = write_gpkg(tmp_path / "out" / "signs.gpkg", _layers(tables))
    listed = {name: kind for name, kind in pyogrio.list_layers(path)}
    assert listed == {"signs": "Point", "observations": "Point", "track": "LineString", "frames": "Point"}
    signs = gpd.read_file(path, layer="signs")
    assert signs.crs.to_epsg() == 4326
    assert list(signs["traffic_sign"]) == ["DE:240", "DE:239,DE:1022-10"]
    assert signs.geometry.iloc[0].x == pytest.approx(13.40002)


def test_track_is_the_ride_and_frames_carry_the_filter_verdict(tables: Tables, tmp_path: Path) -> None:
    path = write_gpkg(tmp_path / "signs.gpkg", _layers(tables))
    track = gpd.read_file(path, layer="track")
    assert len(track) == 1 and track.loc[0, "n_fixes"] == 6
    # 5 steps of 0.00005° latitude ≈ 5 × 5.56 m
    assert track.loc[0, "length_m"] == pytest.approx(27.8, abs=0.2)
    # a DateTime field (QGIS's temporal controller and date filters need one), not the records' text
    assert track.loc[0, "start_time"] == pd.Timestamp("2023-11-14T22:13:20Z")
    assert pyogrio.read_info(path, layer="track")["dtypes"].tolist()[1:3] == ["datetime64[ms]"] * 2
    frames = gpd.read_file(path, layer="frames")
    assert list(frames["keep"]) == [True, False, True, False, True, False]
    assert list(frames["n_detections"]) == [1, 0, 1, 0, 0, 0]
    assert frames.loc[0, "reasons"] == "speed_drop"


def test_empty_layers_keep_their_type_and_lists_become_text(tmp_path: Path) -> None:
    empty = gpd.GeoDataFrame({"traffic_sign": []}, geometry=[], crs="EPSG:4326")
    listed = gpd.GeoDataFrame(
        {"traffic_sign": ["DE:240"], "observation_files": [("a.jpg", "b.jpg")]},
        geometry=[Point(13.4, 52.5)],
        crs="EPSG:4326",
    )
    path = write_gpkg(tmp_path / "s.gpkg", {"signs": empty, "observations": listed})
    assert dict(pyogrio.list_layers(path).tolist()) == {"signs": "Point", "observations": "Point"}
    assert gpd.read_file(path, layer="observations").loc[0, "observation_files"] == "a.jpg;b.jpg"


def test_a_time_column_that_holds_no_times_stays_text(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    layer = gpd.GeoDataFrame(
        {"time": ["2023-11-14T22:13:20.000Z", "yesterday"]}, geometry=[Point(13.4, 52.5)] * 2, crs="EPSG:4326"
    )
    path = write_gpkg(tmp_path / "s.gpkg", {"frames": layer})
    assert list(gpd.read_file(path, layer="frames")["time"]) == ["2023-11-14T22:13:20.000Z", "yesterday"]
    assert "not ISO 8601 times" in caplog.text


def test_a_failed_write_leaves_the_old_file_and_no_temp_files(
    tables: Tables, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write_gpkg(tmp_path / "signs.gpkg", {"signs": tables.signs})
    before = path.read_bytes()
    calls = []

    def fail_on_second_layer(*args: object, **kwargs: object) -> None:
        calls.append(kwargs["layer"])
        if len(calls) == 2:
            raise OSError("disk full")
        real_write(*args, **kwargs)

    real_write = pyogrio.write_dataframe
    monkeypatch.setattr(pyogrio, "write_dataframe", fail_on_second_layer)
    with pytest.raises(OSError, match="disk full"):
        gpkg.write_gpkg(path, _layers(tables))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["signs.gpkg", "tour"]


def test_written_as_geopackage_1_2_which_gdal_3_6_reads_without_a_warning(
    tables: Tables, tmp_path: Path
) -> None:
    import sqlite3

    path = write_gpkg(tmp_path / "signs.gpkg", _layers(tables))
    header = path.read_bytes()[:100]  # the SQLite header: user_version at 60, application_id at 68
    assert int.from_bytes(header[60:64], "big") == gpkg.GPKG_USER_VERSION == 10200
    assert header[68:72] == b"GPKG"
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA application_id").fetchone()[0] == 0x47504B47
        assert db.execute("PRAGMA user_version").fetchone()[0] == 10200
        assert len(db.execute("SELECT table_name FROM gpkg_contents").fetchall()) == 4


def test_lists_read_back_from_geojson_are_joined_too(tmp_path: Path) -> None:
    import numpy as np

    signs = gpd.GeoDataFrame(
        {"traffic_sign": ["DE:240"], "frames": [np.array(["a.jpg", "b.jpg"])]},
        geometry=[Point(13.4, 52.5)],
        crs="EPSG:4326",
    )
    path = write_gpkg(tmp_path / "s.gpkg", {"signs": signs})
    assert gpd.read_file(path, layer="signs").loc[0, "frames"] == "a.jpg;b.jpg"
