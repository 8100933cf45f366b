"""JOSM ``.osm`` file: one node per mapped sign, for review in JOSM — never for direct upload.

Choices (also in DESIGN.md):

- ``upload="never"`` on the root element. JOSM then refuses to upload this layer at all (``"false"``
  only warns). Machine-made positions are accurate to metres, not centimetres, and OSM's automated-
  edits rules want a human to check every object. The mapper copies the nodes they have verified
  (Ctrl+C, then Ctrl+Shift+V into their own data layer) and moves them to the real post.
- Negative ids: new objects, as JOSM expects.
- Tags on the node: ``traffic_sign`` (main sign and plates on one post as ``DE:239,1022-10``, the OSM
  wiki's convention), ``direction`` (integer degrees the sign faces), ``source=geosigns`` and a
  ``fixme`` with the position accuracy. The catalogue's suggested tags (``highway=path``,
  ``bicycle=designated`` …) describe the *way* the sign applies to; on a node they would map a
  wrong feature, so they go into ``note`` as text for the mapper to apply to the way by hand.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING

from geosigns import __version__
from geosigns.atomic import atomic_path
from geosigns.catalogue import join_codes, sign_codes
from geosigns.records import CRS

if TYPE_CHECKING:
    import geopandas as gpd

    from geosigns.catalogue import Catalogue

UPLOAD_POLICY = "never"


def osm_traffic_sign(value: str) -> str:
    """``DE:239,DE:1022-10`` → ``DE:239,1022-10``: the country prefix is written once, on the first code."""
    return join_codes([c.strip() for c in str(value).split(",") if c.strip()])


def suggested_way_tags(value: str, catalogue: Catalogue | None) -> list[str]:
    """The catalogue's suggested way tags for every code of a (possibly combined) sign value, in order;
    the tags of a sign that is a relation (``type=restriction``, …) are :func:`suggested_relation_tags`."""
    return _suggested_tags(value, catalogue, relation=False)


def suggested_relation_tags(value: str, catalogue: Catalogue | None) -> list[str]:
    """The tags of the relation a sign implies (DE:267: ``type=restriction``, ``restriction=no_entry``)."""
    return _suggested_tags(value, catalogue, relation=True)


def _suggested_tags(value: str, catalogue: Catalogue | None, relation: bool) -> list[str]:
    if catalogue is None:
        return []
    tags: list[str] = []
    for full in sign_codes(value):
        if full in catalogue:
            own = catalogue[full].tags
            if any(t.startswith("type=") for t in own) == relation:
                tags += [t for t in own if t not in tags]
    return tags


def signs_to_osm(signs: gpd.GeoDataFrame, catalogue: Catalogue | None = None) -> ET.ElementTree:
    """Build the JOSM document; signs need ``traffic_sign``, ``direction`` and Point geometries."""
    if signs.crs is not None and signs.crs != CRS:
        signs = signs.to_crs(CRS)
    root = ET.Element("osm", version="0.6", generator=f"geosigns {__version__}", upload=UPLOAD_POLICY)
    if len(signs):
        minx, miny, maxx, maxy = signs.total_bounds
        ET.SubElement(
            root,
            "bounds",
            minlat=f"{miny:.7f}",
            minlon=f"{minx:.7f}",
            maxlat=f"{maxy:.7f}",
            maxlon=f"{maxx:.7f}",
            origin=f"geosigns {__version__}",
        )
    for i, (_, sign) in enumerate(signs.iterrows(), start=1):
        point = sign.geometry
        node = ET.SubElement(
            root, "node", id=str(-i), visible="true", lat=f"{point.y:.7f}", lon=f"{point.x:.7f}"
        )
        for key, value in _node_tags(sign, catalogue):
            ET.SubElement(node, "tag", k=key, v=value)
    ET.indent(root, space="  ")
    return ET.ElementTree(root)


def write_osm(signs: gpd.GeoDataFrame, path: Path, catalogue: Catalogue | None = None) -> Path:
    """Write the signs as a JOSM file, atomically (temp file + rename)."""
    path = Path(path)
    tree = signs_to_osm(signs, catalogue)
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        tree.write(fh, encoding="UTF-8", xml_declaration=True)
        fh.write(b"\n")
    return path


def _node_tags(sign: object, catalogue: Catalogue | None) -> list[tuple[str, str]]:
    get = sign.get  # type: ignore[attr-defined]
    value = str(get("traffic_sign", ""))
    tags = [("traffic_sign", osm_traffic_sign(value))]
    direction = _finite(get("direction"))
    if direction is not None:
        tags.append(("direction", str(round(direction) % 360)))
    accuracy_m = _finite(get("accuracy_m"))
    n_obs = get("n_observations")
    seen = f"seen {int(n_obs)}×" if _finite(n_obs) is not None else "detected"
    where = f"±{accuracy_m:.0f} m" if accuracy_m is not None else "unknown accuracy"
    tags.append(("fixme", f"geosigns: {seen}, position {where}; check the post and the sign on the ground"))
    notes = []
    way_tags, relation_tags = suggested_way_tags(value, catalogue), suggested_relation_tags(value, catalogue)
    if way_tags:
        notes.append("suggested tags for the way this sign applies to: " + "; ".join(way_tags))
    if relation_tags:
        notes.append("suggested tags for a relation this sign implies: " + "; ".join(relation_tags))
    if notes:
        tags.append(("note", " / ".join(notes)))
    tags.append(("source", "geosigns"))
    return sorted(tags)


def _finite(value: object) -> float | None:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None
