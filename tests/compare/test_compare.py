"""geosigns compare: small OSM files built here, one of each finding, and every bad input."""

from __future__ import annotations

import json
import math
import re
import sqlite3
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import geopandas as gpd
import osmium
import pyogrio
import pytest
from click.testing import CliRunner

from geosigns.catalogue import load_catalogue, sign_codes
from geosigns.cli import cli
from geosigns.compare import (
    CompareConfig,
    ExtractError,
    NotProcessedError,
    compare_outputs,
)
from geosigns.compare.extract import BoundingBox, OsmExtract, facing_deg, read_extract
from geosigns.compare.match import Finding, SeenSign, match_signs, missing_tags
from geosigns.errors import GeosignsError, OutputExistsError
from geosigns.export.geojson import write_geojson

LAT0, LON0 = 52.5, 13.4
M_PER_DEG = 111_320.0


def lonlat(x_m: float, y_m: float) -> tuple[float, float]:
    """Local metres east/north of (LON0, LAT0) → degrees."""
    return LON0 + x_m / (M_PER_DEG * math.cos(math.radians(LAT0))), LAT0 + y_m / M_PER_DEG


@dataclass
class Osm:
    """A tiny OSM document: nodes at local metres, ways over node ids."""

    nodes: list[tuple[int, float, float, dict[str, str]]] = field(default_factory=list)
    ways: list[tuple[int, list[int], dict[str, str]]] = field(default_factory=list)
    bounds: tuple[float, float, float, float] | None = (-1000.0, -1000.0, 1000.0, 1000.0)

    def node(self, osm_id: int, x_m: float, y_m: float, **tags: str) -> int:
        self.nodes.append((osm_id, x_m, y_m, {k.replace("__", ":"): v for k, v in tags.items()}))
        return osm_id

    def way(self, osm_id: int, points_m: list[tuple[float, float]], **tags: str) -> None:
        ids = [self.node(osm_id * 100 + i, x, y) for i, (x, y) in enumerate(points_m)]
        self.ways.append((osm_id, ids, {k.replace("__", ":"): v for k, v in tags.items()}))

    def write_xml(self, path: Path) -> Path:
        root = ET.Element("osm", version="0.6", generator="test")
        if self.bounds is not None:
            (w, s), (e, n) = lonlat(*self.bounds[:2]), lonlat(*self.bounds[2:])
            ET.SubElement(root, "bounds", minlon=f"{w}", minlat=f"{s}", maxlon=f"{e}", maxlat=f"{n}")
        for osm_id, x, y, tags in sorted(self.nodes):
            lon, lat = lonlat(x, y)
            node = ET.SubElement(
                root, "node", id=str(osm_id), version="1", lat=f"{lat:.8f}", lon=f"{lon:.8f}"
            )
            for k, v in tags.items():
                ET.SubElement(node, "tag", k=k, v=v)
        for osm_id, ids, tags in self.ways:
            way = ET.SubElement(root, "way", id=str(osm_id), version="1")
            for ref in ids:
                ET.SubElement(way, "nd", ref=str(ref))
            for k, v in tags.items():
                ET.SubElement(way, "tag", k=k, v=v)
        ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)
        return path

    def write_pbf(self, path: Path) -> Path:
        writer = osmium.SimpleWriter(str(path), overwrite=True)
        try:
            for osm_id, x, y, tags in sorted(self.nodes):
                writer.add_node(osmium.osm.mutable.Node(id=osm_id, location=lonlat(x, y), tags=tags))
            for osm_id, ids, tags in self.ways:
                writer.add_way(osmium.osm.mutable.Way(id=osm_id, nodes=ids, tags=tags))
        finally:
            writer.close()
        return path


def street() -> Osm:
    """An eastbound street with a cycleway, a shared path, a bicycle road and signs mapped beside them."""
    osm = Osm()
    osm.way(100, [(-200, 0), (0, 0), (290, 0)], highway="residential", name="Teststraße")
    osm.way(101, [(0, -4), (100, -4)], highway="cycleway")
    osm.way(102, [(140, -4), (250, -4)], highway="path", bicycle="designated", foot="designated")
    osm.way(103, [(290, 0), (500, 0)], highway="residential")
    osm.way(104, [(400, -4), (500, -4)], highway="cycleway", traffic_sign="DE:237")
    osm.node(1, 6, -6, traffic_sign="DE:237", direction="W")  # the seen DE:237: SAME
    osm.node(2, 151, -6, traffic_sign="DE:240")  # seen DE:241-30: CHANGED
    return osm


# the rider goes east (heading 90°), so every sign faces west
SEEN = [
    ("DE:237", 5.0, -6.0),  # SAME (node 1); governs the cycleway, which implies bicycle=designated
    ("DE:241-30", 150.0, -6.0),  # CHANGED (node 2); governs path 102, which lacks segregated=yes
    ("DE:244.1", 292.0, -4.0),  # NEW; governs street 103, which lacks bicycle_road=yes
    ("DE:237", 420.0, -6.0),  # SAME: cycleway 104 carries traffic_sign=DE:237
]


def write_processed(out: Path, seen: list[tuple[str, float, float]] = SEEN) -> Path:
    """An output folder as `geosigns process` leaves it (only what compare reads)."""
    points = [lonlat(x, y) for _, x, y in seen]
    signs = gpd.GeoDataFrame(
        {
            "sign_id": list(range(len(seen))),
            "traffic_sign": [v for v, _, _ in seen],
            "direction": [270.0] * len(seen),
            "accuracy_m": [3.0] * len(seen),
            "score": [0.9] * len(seen),
            "n_observations": [2] * len(seen),
            "first_seen": [f"2026-06-01T10:00:{10 + i:02d}.000Z" for i in range(len(seen))],
            "last_seen": [f"2026-06-01T10:00:{12 + i:02d}.000Z" for i in range(len(seen))],
            "frames": [[f"frame_{i:05d}.jpg", f"frame_{i + 1:05d}.jpg"] for i in range(len(seen))],
        },
        geometry=gpd.points_from_xy([p[0] for p in points], [p[1] for p in points]),
        crs="EPSG:4326",
    )
    write_geojson(signs, out / "signs.geojson")
    (out / "reports").mkdir(exist_ok=True)
    (out / "reports" / "localize.json").write_text(json.dumps({"stage": "localize", "finished": True}))
    return out


@pytest.fixture
def processed(tmp_path: Path) -> Path:
    return write_processed(tmp_path / "out")


def _by_status(result_findings: tuple[Finding, ...]) -> dict[str, list[Finding]]:
    out: dict[str, list[Finding]] = {}
    for f in result_findings:
        out.setdefault(f.status, []).append(f)
    return out


def test_every_finding_against_a_small_extract(processed: Path, tmp_path: Path) -> None:
    extract = street().write_xml(tmp_path / "area.osm")
    result = compare_outputs(processed, extract, tmp_path / "review")
    assert result.counts == {"SAME": 2, "CHANGED": 1, "NEW": 1, "WAY_TAGS": 2}
    found = _by_status(result.findings)

    same = {str(f.osm_ref): f for f in found["SAME"]}
    assert sorted(same) == ["node/1", "way/104"]
    assert all(f.traffic_sign == "DE:237" for f in same.values())
    # the seen DE:237 signs stand 1 m beside node 1 and 2 m beside cycleway 104
    assert same["node/1"].distance_m == pytest.approx(1.0, abs=0.05)
    assert same["way/104"].distance_m == pytest.approx(2.0, abs=0.05)

    (changed,) = found["CHANGED"]
    assert changed.osm_ref == "node/2" and changed.osm_tags == {"traffic_sign": "DE:240"}
    assert changed.suggested_tags == {"traffic_sign": "DE:241-30"}
    assert "DE:240 → DE:241-30" in changed.suggestion

    (new,) = found["NEW"]
    assert new.traffic_sign == "DE:244.1" and new.osm_id is None
    assert new.frames == ("frame_00002.jpg", "frame_00003.jpg")
    assert new.first_seen == "2026-06-01T10:00:12.000Z"

    ways = {f.osm_id: f for f in found["WAY_TAGS"]}
    assert set(ways) == {102, 103}  # not 101: highway=cycleway already implies bicycle=designated
    assert ways[102].suggested_tags == {"segregated": "yes"}
    assert ways[102].osm_tags["highway"] == "path"
    assert ways[103].suggested_tags == {"bicycle_road": "yes"}
    assert ways[103].traffic_sign == "DE:244.1" and ways[103].sign_ids == (2,)
    # the finding sits on the way, next to the sign (the sign stands 4 m beside the street)
    assert ways[103].distance_m == pytest.approx(4.0, abs=0.1)


def test_the_review_files_for_qgis_josm_and_maproulette(processed: Path, tmp_path: Path) -> None:
    review = tmp_path / "review"
    result = compare_outputs(processed, street().write_xml(tmp_path / "area.osm"), review)
    assert sorted(p.name for p in result.outputs.values()) == [
        "new-signs.osm",
        "review.geojson",
        "review.gpkg",
    ]
    assert sorted(p.name for p in review.iterdir()) == ["new-signs.osm", "review.geojson", "review.gpkg"]

    collection = json.loads((review / "review.geojson").read_text())
    assert collection["type"] == "FeatureCollection" and "crs" not in collection
    features = collection["features"]
    assert len(features) == 6 and len({f["id"] for f in features}) == 6  # one task per feature
    assert all(f["geometry"]["type"] == "Point" for f in features)
    changed = next(f for f in features if f["properties"]["status"] == "CHANGED")
    assert changed["id"] == "changed-node-2"
    assert changed["properties"]["osm_id"] == "node/2"
    assert json.loads(changed["properties"]["osm_tags"]) == {"traffic_sign": "DE:240"}
    assert changed["properties"]["frames"] == ["frame_00001.jpg", "frame_00002.jpg"]
    assert {"accuracy_m", "suggestion", "suggested_tags", "first_seen", "last_seen"} <= set(
        changed["properties"]
    )

    layer = gpd.read_file(review / "review.gpkg", layer="review")
    assert dict(pyogrio.list_layers(review / "review.gpkg").tolist()) == {"review": "Point"}
    assert sorted(layer["status"]) == ["CHANGED", "NEW", "SAME", "SAME", "WAY_TAGS", "WAY_TAGS"]
    row = layer.loc[layer["status"] == "CHANGED"].iloc[0]
    assert json.loads(row["osm_tags"]) == {"traffic_sign": "DE:240"}
    assert row["frames"] == "frame_00001.jpg;frame_00002.jpg"
    with sqlite3.connect(review / "review.gpkg") as db:
        assert db.execute("PRAGMA user_version").fetchone()[0] == 10200

    root = ET.parse(review / "new-signs.osm").getroot()
    assert root.get("upload") == "never"
    nodes = root.findall("node")
    assert len(nodes) == 1
    assert {t.get("k"): t.get("v") for t in nodes[0].findall("tag")}["traffic_sign"] == "DE:244.1"
    read_back = [dict(o.tags) for o in osmium.FileProcessor(str(review / "new-signs.osm"))]
    assert len(read_back) == 1 and read_back[0]["traffic_sign"] == "DE:244.1"


def test_pbf_extract_gives_the_same_findings(processed: Path, tmp_path: Path) -> None:
    xml = compare_outputs(processed, street().write_xml(tmp_path / "a.osm"), tmp_path / "x")
    pbf = compare_outputs(processed, street().write_pbf(tmp_path / "a.osm.pbf"), tmp_path / "p")
    assert xml.counts == pbf.counts
    assert [f.osm_ref for f in xml.findings] == [f.osm_ref for f in pbf.findings]


def test_no_same_leaves_only_what_to_fix(processed: Path, tmp_path: Path) -> None:
    result = compare_outputs(processed, street().write_xml(tmp_path / "a.osm"), include_same=False)
    everything = compare_outputs(processed, street().write_xml(tmp_path / "b.osm"), tmp_path / "all")
    # left out of the files, not of the counts: the summary had said "0 already in OSM"
    assert result.counts == everything.counts and result.counts["SAME"] == 2
    assert "2 already in OSM (left out of the files)" in result.summary()
    assert not result.to_json()["same_in_files"] and everything.to_json()["same_in_files"]
    assert result.review_dir == processed  # the default: beside signs.geojson
    features = json.loads((processed / "review.geojson").read_text())["features"]
    assert {f["properties"]["status"] for f in features} == {"CHANGED", "NEW", "WAY_TAGS"}


def test_a_sign_facing_the_other_way_is_another_sign(tmp_path: Path) -> None:
    osm = street()
    osm.node(3, 292, -4, traffic_sign="DE:244.1", direction="90")  # faces east: the back of ours
    out = write_processed(tmp_path / "out")
    result = compare_outputs(out, osm.write_xml(tmp_path / "a.osm"), tmp_path / "r")
    assert result.counts["NEW"] == 1
    osm.nodes[-1] = (3, 292, -4, {"traffic_sign": "DE:244.1", "direction": "W"})
    again = compare_outputs(out, osm.write_xml(tmp_path / "b.osm"), tmp_path / "r2")
    assert again.counts["NEW"] == 0 and again.counts["SAME"] == 3


def test_forward_on_a_way_node_faces_against_the_way() -> None:
    osm = Osm()  # a way drawn eastward; its second node carries a sign for eastbound traffic
    osm.nodes = [(1, 0, 0, {}), (2, 50, 0, {"traffic_sign:forward": "DE:244.1"}), (3, 100, 0, {})]
    osm.ways = [(100, [1, 2, 3], {"highway": "residential"})]
    seen = [SeenSign(0, "DE:244.1", *lonlat(50, -3), accuracy_m=3.0, direction_deg=270.0)]
    extract = _extract(osm)
    cfg = CompareConfig()
    cat = load_catalogue()
    assert match_signs(seen, extract, cat, cfg).findings[0].status == "SAME"
    eastbound_back = [SeenSign(0, "DE:244.1", *lonlat(50, 3), accuracy_m=3.0, direction_deg=90.0)]
    assert match_signs(eastbound_back, extract, cat, cfg).findings[0].status == "NEW"


def _extract(osm: Osm) -> OsmExtract:
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        path = osm.write_xml(Path(folder) / "x.osm")
        area = BoundingBox(*lonlat(-500, -500), *lonlat(500, 500))
        return read_extract(path, area)


def test_two_posts_do_not_share_one_node_and_a_plate_missed_is_still_the_same_sign() -> None:
    osm = Osm()
    osm.way(100, [(-50, 0), (100, 0)], highway="footway")
    osm.node(1, 10, -3, traffic_sign="DE:239,1022-10")
    seen = [
        SeenSign(0, "DE:239", *lonlat(10, -3), accuracy_m=2.0, direction_deg=270.0),
        SeenSign(1, "DE:239", *lonlat(14, -3), accuracy_m=2.0, direction_deg=270.0),
    ]
    findings = match_signs(seen, _extract(osm), load_catalogue(), CompareConfig()).findings
    assert [f.status for f in findings if f.status != "WAY_TAGS"] == ["SAME", "NEW"]


def test_implied_tags_lacking_contradicting_or_implied() -> None:
    cat = load_catalogue()
    rows = cat.implied_way_tags("DE:240")
    assert [r.tag for r in rows] == ["bicycle=designated", "foot=designated", "segregated=no"]
    assert all(r.source.startswith("https://wiki.openstreetmap.org/") for r in rows)
    assert missing_tags({"highway": "path", "bicycle": "yes", "foot": "designated"}, rows) == [
        ("bicycle", "yes", "designated"),
        ("segregated", None, "no"),
    ]
    # highway=cycleway means bicycle=designated; highway=footway means foot=designated
    assert missing_tags({"highway": "cycleway", "foot": "designated", "segregated": "no"}, rows) == []
    assert [r.tag for r in cat.implied_way_tags("DE:237")] == ["bicycle=designated"]
    assert [r.tag for r in cat.implied_way_tags("DE:244.1")] == ["bicycle_road=yes"]
    assert [r.tag for r in cat.implied_way_tags("DE:239,1022-10")] == ["foot=designated", "bicycle=yes"]
    # the most specific entry wins: 267 with "Radfahrer frei" opens a one-way street to cyclists
    assert [r.tag for r in cat.implied_way_tags("DE:267,1022-10")] == ["oneway:bicycle=no"]
    assert cat.implied_way_tags("DE:267") == ()


def test_a_cycleway_sign_governs_the_cycleway_not_the_road_beside_it(tmp_path: Path) -> None:
    osm = Osm()
    osm.way(100, [(-50, 0), (200, 0)], highway="residential")
    osm.way(101, [(0, -5), (200, -5)], highway="path")  # the shared path, 5 m right of the road
    seen = [SeenSign(0, "DE:240", *lonlat(20, -2.5), accuracy_m=3.0, direction_deg=270.0)]
    findings = match_signs(seen, _extract(osm), load_catalogue(), CompareConfig()).findings
    (way,) = [f for f in findings if f.status == "WAY_TAGS"]
    assert way.osm_id == 101
    assert way.suggested_tags == {"bicycle": "designated", "foot": "designated", "segregated": "no"}


def test_the_way_ahead_not_a_crossing_street() -> None:
    osm = Osm()
    osm.way(100, [(0, -100), (0, 100)], highway="residential")  # a north-south street crossing here
    osm.way(101, [(3, 0), (200, 0)], highway="residential")  # where the eastbound rider goes on
    seen = [SeenSign(0, "DE:244.1", *lonlat(2, -3), accuracy_m=3.0, direction_deg=270.0)]
    findings = match_signs(seen, _extract(osm), load_catalogue(), CompareConfig()).findings
    assert [f.osm_id for f in findings if f.status == "WAY_TAGS"] == [101]


def test_sign_values_and_directions() -> None:
    assert sign_codes("DE:239,1022-10") == ("DE:239", "DE:1022-10")
    assert sign_codes("DE:239; DE:1022-10") == ("DE:239", "DE:1022-10")
    assert (
        facing_deg("NE") == 45.0
        and facing_deg("north") == 0.0
        and facing_deg("West") == 270.0
        and facing_deg("270") == 270.0
        and facing_deg("forward") is None
    )


# --- bad input: one line, nothing written ----------------------------------------------------------


def _one_line_error(args: list[str]) -> str:
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    return lines[0]


def test_bad_extracts_are_one_line_errors_and_nothing_is_written(processed: Path, tmp_path: Path) -> None:
    review = tmp_path / "review"
    pbf = street().write_pbf(tmp_path / "full.osm.pbf")
    truncated = tmp_path / "cut.osm.pbf"
    truncated.write_bytes(pbf.read_bytes()[: len(pbf.read_bytes()) // 2])
    text = tmp_path / "notes.osm"
    text.write_text("these are my notes, not OpenStreetMap data\n")
    elsewhere = street()
    elsewhere.bounds = (5000.0, 5000.0, 6000.0, 6000.0)
    xml = street().write_xml(tmp_path / "street.osm").read_text()
    bad_bounds = tmp_path / "bad_bounds.osm"
    bad_bounds.write_text(xml.replace('minlat="', 'minlat="x', 1))
    bad_node = tmp_path / "bad_node.osm"
    bad_node.write_text(xml.replace(' lat="', ' lat="abc', 1))
    huge_id = tmp_path / "huge_id.osm"
    huge_id.write_text(xml.replace('<node id="', '<node id="99999999999999999999', 1))
    cases = {
        huge_id: "illegal id",  # beyond 64 bits: a ValueError of libosmium's, had been an internal error
        bad_bounds: "not a readable OSM file",  # osmium's InvalidLocationError, not a RuntimeError
        bad_node: "not a readable OSM file",
        truncated: "not a readable OSM file",
        text: "not a readable OSM file",
        elsewhere.write_xml(tmp_path / "elsewhere.osm"): "not the tour's area",
    }
    for path, message in cases.items():
        line = _one_line_error(["compare", str(processed), "--osm", str(path), "-o", str(review)])
        assert message in line
        with pytest.raises(ExtractError):
            compare_outputs(processed, path, review)
    assert not review.exists() or list(review.iterdir()) == []
    missing = tmp_path / "missing.osm.pbf"
    with pytest.raises(ExtractError, match="does not exist"):
        compare_outputs(processed, missing, review)
    result = CliRunner().invoke(cli, ["compare", str(processed), "--osm", str(missing), "-o", str(review)])
    assert result.exit_code == 2 and f"File '{missing}' does not exist" in result.stderr  # a usage error


def test_an_extract_without_bounds_must_hold_the_tour(processed: Path, tmp_path: Path) -> None:
    far = Osm(bounds=None)
    far.way(100, [(5000, 5000), (5100, 5000)], highway="residential")
    with pytest.raises(ExtractError, match="not the tour's area"):
        compare_outputs(processed, far.write_xml(tmp_path / "far.osm"), tmp_path / "r")
    empty = Osm(bounds=None)
    with pytest.raises(ExtractError, match="holds no roads or signs"):
        compare_outputs(processed, empty.write_xml(tmp_path / "empty.osm"), tmp_path / "r")
    near = street()
    near.bounds = None  # the roads around the signs are enough to show coverage
    assert (
        compare_outputs(processed, near.write_xml(tmp_path / "near.osm"), tmp_path / "r").counts["NEW"] == 1
    )


def test_a_folder_never_processed(tmp_path: Path) -> None:
    extract = street().write_xml(tmp_path / "a.osm")
    (tmp_path / "tour").mkdir()
    line = _one_line_error(["compare", str(tmp_path / "tour"), "--osm", str(extract)])
    assert "never processed" in line and "geosigns process" in line
    with pytest.raises(NotProcessedError):
        compare_outputs(tmp_path / "nothing-here", extract)
    unfinished = write_processed(tmp_path / "half")
    (unfinished / "reports" / "localize.json").write_text('{"stage": "localize", "finished": false}')
    with pytest.raises(NotProcessedError, match="did not finish"):
        compare_outputs(unfinished, extract)
    assert sorted(p.name for p in unfinished.iterdir()) == ["reports", "signs.geojson"]
    edited = write_processed(tmp_path / "edited")
    doc = json.loads((edited / "signs.geojson").read_text())
    doc["features"][0]["geometry"] = None  # a hand edit: had been an internal error
    (edited / "signs.geojson").write_text(json.dumps(doc))
    line = _one_line_error(["compare", str(edited), "--osm", str(extract)])
    assert "a sign without a point" in line
    for sign_id in ("abc", None, 1.5):  # a hand edit: had been an internal error (int('abc'), int(NaN))
        doc = json.loads((write_processed(tmp_path / "ids") / "signs.geojson").read_text())
        doc["features"][0]["properties"]["sign_id"] = sign_id
        (tmp_path / "ids" / "signs.geojson").write_text(json.dumps(doc))
        line = _one_line_error(["compare", str(tmp_path / "ids"), "--osm", str(extract)])
        assert "a sign_id that is no whole number" in line, sign_id


def test_existing_review_needs_force_and_a_failed_write_leaves_none(
    processed: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    extract = street().write_xml(tmp_path / "a.osm")
    review = tmp_path / "review"
    compare_outputs(processed, extract, review)
    before = (review / "review.geojson").read_bytes()
    with pytest.raises(OutputExistsError, match="--force"):
        compare_outputs(processed, extract, review)
    compare_outputs(processed, extract, review, force=True)

    import geosigns.export.gpkg as gpkg

    def broken(path: Path, layers: object) -> Path:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(gpkg, "write_gpkg", broken)
    fresh = tmp_path / "fresh"

    def no_space(folder: Path) -> str:
        return f"^cannot write the review into {re.escape(str(folder))}: No space left on device$"

    with pytest.raises(GeosignsError, match=no_space(fresh)) as e:
        compare_outputs(processed, extract, fresh)
    assert type(e.value) is GeosignsError and isinstance(e.value.__cause__, OSError)
    assert not fresh.exists() or list(fresh.iterdir()) == []  # not even review.geojson, no temp files
    with pytest.raises(GeosignsError, match=no_space(review)):
        compare_outputs(processed, extract, review, force=True)
    assert (review / "review.geojson").read_bytes() == before  # the old review stays whole
    assert sorted(p.name for p in review.iterdir()) == ["new-signs.osm", "review.geojson", "review.gpkg"]


def test_cli_summary(processed: Path, tmp_path: Path) -> None:
    extract = street().write_xml(tmp_path / "a.osm")
    result = CliRunner().invoke(
        cli, ["compare", str(processed), "--osm", str(extract), "-o", str(tmp_path / "r")]
    )
    assert result.exit_code == 0, result.output
    assert "1 new, 1 changed, 2 already in OSM" in result.output
    assert "2 ways lack or contradict" in result.output
    assert "check every change on the photos" in result.output
    again = CliRunner().invoke(
        cli, ["compare", str(processed), "--osm", str(extract), "-o", str(tmp_path / "r"), "--format", "json"]
    )
    assert again.exit_code == 1 and "--force" in again.output
    as_json = CliRunner().invoke(
        cli,
        [
            "compare",
            str(processed),
            "--osm",
            str(extract),
            "-o",
            str(tmp_path / "r"),
            "--force",
            "--format",
            "json",
        ],
    )
    assert json.loads(as_json.output)["counts"] == {"SAME": 2, "CHANGED": 1, "NEW": 1, "WAY_TAGS": 2}


def test_two_findings_on_one_node_get_their_own_task_names() -> None:
    """A node with traffic_sign:forward and :backward, each changed, seen from both directions: two
    CHANGED findings of one node had shared the id a MapRoulette challenge names its tasks by."""
    from geosigns.compare.review import finding_ids, review_collection

    def changed(sign_id: int, value: str, node: int = 2) -> Finding:
        return Finding("CHANGED", value, (sign_id,), 13.4, 52.5, 3.0, 90.0, "node", node)

    findings = [changed(1, "DE:241-30"), changed(2, "DE:237"), changed(3, "DE:240", node=3)]
    names = ["changed-node-2-changed-sign-1", "changed-node-2-changed-sign-2", "changed-node-3"]
    assert finding_ids(findings) == names
    ids = [f["id"] for f in review_collection(findings)["features"]]
    assert len(set(ids)) == 3
