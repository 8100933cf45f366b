"""The review's files: ``review.geojson``, ``review.gpkg`` (layer ``review``) and ``new-signs.osm``.

``review.geojson`` is one RFC 7946 FeatureCollection, one Point feature per finding, each with a
unique top-level ``id`` (``new-sign-7``, ``changed-node-123``, ``way_tags-way-45``). QGIS opens it
as a layer; MapRoulette accepts it as a challenge's GeoJSON ("traditional" format: each feature of
the collection becomes one task, named by its ``id``). Its properties:

    status          SAME | CHANGED | NEW | WAY_TAGS
    traffic_sign    the seen value (WAY_TAGS: the governing signs' values, ';'-joined)
    sign_ids        the fused signs' ``sign_id`` in signs.geojson
    osm_id          ``node/123`` / ``way/45`` (null for NEW); osm_tags: its current tags (JSON text)
    suggestion      what to change, in words; suggested_tags: the tags to set (JSON text)
    accuracy_m, distance_m (sign → OSM object), direction (the compass direction the sign faces)
    first_seen, last_seen (ISO 8601 UTC), frames (the image files that show the sign)

The tags are JSON *text*, not objects: QGIS 3.22 (GDAL 3.6) opens object properties but cannot save
the layer again ("Unsupported type for field osm_tags"); lists (``frames``, ``sign_ids``) are fine. In
``review.gpkg`` the lists are ';'-joined, as in ``signs.gpkg``.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from geosigns.records import CRS

if TYPE_CHECKING:
    import geopandas as gpd

    from geosigns.catalogue import Catalogue
    from geosigns.compare.match import Finding

REVIEW_GEOJSON, REVIEW_GPKG, NEW_SIGNS_OSM = "review.geojson", "review.gpkg", "new-signs.osm"
REVIEW_LAYER = "review"


def finding_id(finding: Finding) -> str:
    """A task name: by the OSM object a finding changes, else by its signs (:func:`finding_ids`)."""
    if finding.osm_type is not None and finding.status != "SAME":
        return f"{finding.status.lower()}-{finding.osm_type}-{finding.osm_id}"
    return _by_signs(finding)


def _by_signs(finding: Finding) -> str:
    return f"{finding.status.lower()}-sign-{'-'.join(map(str, finding.sign_ids))}"


def finding_ids(findings: Sequence[Finding]) -> list[str]:
    """A task name per finding, unique within the review: one node can carry two sign values
    (``traffic_sign:forward`` / ``:backward``), each its own finding, named by its signs too then."""
    names = [finding_id(f) for f in findings]
    repeated = {n for n in names if names.count(n) > 1}
    return [f"{n}-{_by_signs(f)}" if n in repeated else n for n, f in zip(names, findings, strict=True)]


def tags_text(tags: Mapping[str, str]) -> str:
    """Tags as JSON text: QGIS 3.22 reads object properties but cannot save them again."""
    return json.dumps(dict(tags), ensure_ascii=False, sort_keys=True)


def properties(finding: Finding) -> dict[str, Any]:
    return {
        "status": finding.status,
        "traffic_sign": finding.traffic_sign,
        "sign_ids": list(finding.sign_ids),
        "osm_id": finding.osm_ref,
        "osm_tags": tags_text(finding.osm_tags),
        "suggestion": finding.suggestion,
        "suggested_tags": tags_text(finding.suggested_tags),
        "accuracy_m": finding.accuracy_m,
        "distance_m": finding.distance_m,
        "direction": finding.direction_deg,
        "first_seen": finding.first_seen,
        "last_seen": finding.last_seen,
        "frames": list(finding.frames),
    }


def review_collection(findings: Sequence[Finding]) -> dict[str, Any]:
    return {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "id": name,
                "geometry": {"type": "Point", "coordinates": [round(f.lon, 7), round(f.lat, 7)]},
                "properties": properties(f),
            }
            for f, name in zip(findings, finding_ids(findings), strict=True)
        ],
    }


def review_layer(findings: Sequence[Finding]) -> gpd.GeoDataFrame:
    """The findings as a GeoDataFrame for the GeoPackage: objects as JSON text, lists ';'-joined."""
    import geopandas as gpd
    import pandas as pd

    rows = []
    for f, name in zip(findings, finding_ids(findings), strict=True):
        row = properties(f)
        row["id"] = name
        row["sign_ids"] = ";".join(map(str, f.sign_ids))
        row["frames"] = ";".join(f.frames)
        rows.append(row)
    columns = ["id", *properties_columns()]
    table = pd.DataFrame(rows, columns=columns)
    geometry = gpd.points_from_xy([f.lon for f in findings], [f.lat for f in findings])
    return gpd.GeoDataFrame(table, geometry=geometry, crs=CRS)


def properties_columns() -> list[str]:
    return [
        "status",
        "traffic_sign",
        "sign_ids",
        "osm_id",
        "osm_tags",
        "suggestion",
        "suggested_tags",
        "accuracy_m",
        "distance_m",
        "direction",
        "first_seen",
        "last_seen",
        "frames",
    ]


def write_review(
    review_dir: Path,
    findings: Sequence[Finding],
    new_signs: gpd.GeoDataFrame,
    catalogue: Catalogue | None,
) -> Mapping[str, Path]:
    """Write the three files together: each to a temporary name, all renamed only once all are written."""
    from geosigns.atomic import atomic_path
    from geosigns.export.gpkg import write_gpkg
    from geosigns.export.osm import signs_to_osm

    review_dir = Path(review_dir)
    targets = {
        "geojson": review_dir / REVIEW_GEOJSON,
        "gpkg": review_dir / REVIEW_GPKG,
        "osm": review_dir / NEW_SIGNS_OSM,
    }
    with contextlib.ExitStack() as stack:  # exits rename in reverse order, only if no write failed
        tmp = {name: stack.enter_context(atomic_path(path)) for name, path in targets.items()}
        with tmp["geojson"].open("w", encoding="utf-8") as fh:
            json.dump(review_collection(findings), fh, ensure_ascii=False, indent=1)
            fh.write("\n")
        write_gpkg(tmp["gpkg"], {REVIEW_LAYER: review_layer(findings)})
        tree = signs_to_osm(new_signs, catalogue)
        with tmp["osm"].open("wb") as fh:
            tree.write(fh, encoding="UTF-8", xml_declaration=True)
            fh.write(b"\n")
    return targets
