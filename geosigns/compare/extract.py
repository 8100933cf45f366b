"""Read what an OSM extract says around a tour: traffic-sign nodes and ways, and the highway ways.

The extract (``.osm``, ``.osm.pbf``, anything libosmium reads by its suffix) is streamed once with
pyosmium: node locations go into osmium's own index (C++), and only objects that can matter come to
Python — nodes tagged ``traffic_sign`` / ``traffic_sign:forward`` / ``traffic_sign:backward`` and ways
tagged ``highway`` or ``traffic_sign`` — and of those only the ones inside the tour's bounding box
plus a margin are kept. So a city or Land extract works; its size costs reading time, not memory in
Python.

Signs in OSM (wiki ``Key:traffic_sign``): a node beside the road, or a node of the way
(``traffic_sign:forward``/``:backward``, or ``direction=forward|backward``, apply in or against the
way's drawing direction), or a way carrying the value of the sign that governs it.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from geosigns.errors import GeosignsError
from geosigns.geometry import EARTH_RADIUS_M

log = logging.getLogger(__name__)

SIGN_KEYS = ("traffic_sign", "traffic_sign:forward", "traffic_sign:backward")
DATA_EXTENT_SLACK_M = 100.0  # without a header box: a sign this far beyond the last road still counts
_CARDINAL = {
    name: i * 22.5
    for i, name in enumerate(
        "N NNE NE ENE E ESE SE SSE S SSW SW WSW W WNW NW NNW".split()  # noqa: SIM905 — reads like the compass
    )
} | {"NORTH": 0.0, "EAST": 90.0, "SOUTH": 180.0, "WEST": 270.0}  # the wiki reads these as N, E, S, W


class ExtractError(GeosignsError):
    """The OSM extract is missing, unreadable, or does not cover the tour."""


@dataclass(frozen=True)
class BoundingBox:
    """WGS84 degrees."""

    west: float
    south: float
    east: float
    north: float

    @classmethod
    def around(cls, lon: Iterable[float], lat: Iterable[float]) -> BoundingBox:
        lons, lats = list(lon), list(lat)
        return cls(min(lons), min(lats), max(lons), max(lats))

    def expanded(self, margin_m: float) -> BoundingBox:
        d_lat = math.degrees(margin_m / EARTH_RADIUS_M)  # a margin, not a measurement: the sphere will do
        mid = math.radians((self.south + self.north) / 2.0)
        d_lon = d_lat / max(math.cos(mid), 1e-6)
        return BoundingBox(self.west - d_lon, self.south - d_lat, self.east + d_lon, self.north + d_lat)

    def contains(self, other: BoundingBox) -> bool:
        return (
            self.west <= other.west
            and self.south <= other.south
            and self.east >= other.east
            and self.north >= other.north
        )

    def intersects(self, west: float, south: float, east: float, north: float) -> bool:
        return not (east < self.west or west > self.east or north < self.south or south > self.north)

    def has(self, lon: float, lat: float) -> bool:
        return self.west <= lon <= self.east and self.south <= lat <= self.north

    def __str__(self) -> str:
        return f"{self.west:.5f},{self.south:.5f},{self.east:.5f},{self.north:.5f}"


@dataclass(frozen=True)
class OsmWay:
    """A ``highway=*`` (or ``traffic_sign``-tagged) way: its node ids and (lon, lat) per located node."""

    osm_id: int
    tags: Mapping[str, str]
    node_ids: tuple[int, ...]
    coords: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class OsmSignNode:
    """One sign value on a node. ``direction``: the tag as written (degrees, a compass point,
    ``forward``/``backward``), or ``forward``/``backward`` from a ``traffic_sign:forward``-style key."""

    osm_id: int
    key: str  # the tag the value came from: traffic_sign, traffic_sign:forward, ...
    value: str
    lon: float
    lat: float
    direction: str | None
    tags: Mapping[str, str]


@dataclass(frozen=True)
class OsmExtract:
    """What the extract holds around the tour (``area``: the box that was read)."""

    path: Path
    area: BoundingBox
    coverage: BoundingBox | None  # the header box, else the objects' extent + DATA_EXTENT_SLACK_M
    sign_nodes: tuple[OsmSignNode, ...]
    ways: tuple[OsmWay, ...]  # highway ways and ways carrying traffic_sign

    @property
    def highways(self) -> tuple[OsmWay, ...]:
        return tuple(w for w in self.ways if "highway" in w.tags and len(w.coords) >= 2)

    @property
    def sign_ways(self) -> tuple[OsmWay, ...]:
        return tuple(w for w in self.ways if "traffic_sign" in w.tags and len(w.coords) >= 2)


def facing_deg(direction: str | None) -> float | None:
    """Compass degrees of a ``direction`` value (``90``, ``E``, ``NNE``, ``north``); None for
    forward/backward/other."""
    if direction is None:
        return None
    text = direction.strip().upper()
    if text in _CARDINAL:
        return _CARDINAL[text]
    try:
        value = float(text.split(";")[0])
    except ValueError:
        return None
    return value % 360.0 if math.isfinite(value) else None


def read_extract(path: Path, area: BoundingBox, tour_area: BoundingBox | None = None) -> OsmExtract:
    """Stream ``path`` and keep what lies in ``area``; raise ExtractError if it does not cover ``tour_area``.

    A missing, truncated or non-OSM file is an ExtractError with a one-line message.
    """
    path = Path(path)
    if not path.is_file():
        raise ExtractError(
            f"OSM extract {path} does not exist; download one of the tour's region (e.g. from "
            "download.geofabrik.de) and pass it with --osm"
        )
    import osmium

    try:
        extract = _read(path, area)
    # libosmium: PBF/XML errors, unknown format, open failures; a coordinate that is no number; an id or
    # version beyond 64 bits ("illegal id", a ValueError)
    except (RuntimeError, ValueError, osmium.InvalidLocationError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ExtractError(
            f"{path} is not a readable OSM file ({reason}); pass an .osm or .osm.pbf extract "
            "(download it again if it was cut short)"
        ) from exc
    wanted = tour_area or area
    if extract.coverage is None or not extract.coverage.contains(wanted):
        covers = f"covers {extract.coverage}" if extract.coverage is not None else "holds no roads or signs"
        raise ExtractError(
            f"OSM extract {path} {covers}, not the tour's area {wanted} (W,S,E,N); "
            "use an extract of the region the tour was ridden in"
        )
    log.info(
        "%s: %d sign nodes, %d ways in %s", path, len(extract.sign_nodes), len(extract.ways), extract.area
    )
    return extract


def _read(path: Path, area: BoundingBox) -> OsmExtract:
    import osmium

    signs_only = osmium.filter.KeyFilter(*SIGN_KEYS)
    signs_only.enable_for(osmium.osm.NODE)
    roads_only = osmium.filter.KeyFilter("highway", "traffic_sign")
    roads_only.enable_for(osmium.osm.WAY)
    processor = (
        osmium.FileProcessor(str(path), osmium.osm.NODE | osmium.osm.WAY)
        .with_locations()
        .with_filter(signs_only)
        .with_filter(roads_only)
    )
    header_box = processor.header.box()
    coverage = (
        BoundingBox(
            header_box.bottom_left.lon,
            header_box.bottom_left.lat,
            header_box.top_right.lon,
            header_box.top_right.lat,
        )
        if header_box.valid()
        else None
    )
    seen_lon: list[float] = []
    seen_lat: list[float] = []
    nodes: list[OsmSignNode] = []
    ways: list[OsmWay] = []
    for obj in processor:
        if isinstance(obj, osmium.osm.Node):
            if not obj.location.valid():
                continue
            lon, lat = obj.location.lon, obj.location.lat
            seen_lon.append(lon)
            seen_lat.append(lat)
            if area.has(lon, lat):
                nodes.extend(_sign_values(obj.id, lon, lat, dict(obj.tags)))
        elif isinstance(obj, osmium.osm.Way):
            located = [(n.ref, n.lon, n.lat) for n in obj.nodes if n.location.valid()]
            if not located:
                continue
            lons = [c[1] for c in located]
            lats = [c[2] for c in located]
            west, east, south, north = min(lons), max(lons), min(lats), max(lats)
            seen_lon += [west, east]
            seen_lat += [south, north]
            if area.intersects(west, south, east, north):
                ways.append(
                    OsmWay(
                        obj.id,
                        dict(obj.tags),
                        tuple(n.ref for n in obj.nodes),
                        tuple((c[1], c[2]) for c in located),
                    )
                )
    if coverage is None and seen_lon:  # no <bounds>: the roads and signs show what the file covers
        coverage = BoundingBox.around(seen_lon, seen_lat).expanded(DATA_EXTENT_SLACK_M)
    return OsmExtract(path, area, coverage, tuple(nodes), tuple(ways))


def _sign_values(osm_id: int, lon: float, lat: float, tags: dict[str, str]) -> list[OsmSignNode]:
    out = []
    for key in SIGN_KEYS:
        value = tags.get(key, "").strip()
        if not value or value in {"yes", "no", "none"}:
            continue
        direction = tags.get("direction") if key == "traffic_sign" else key.rsplit(":", 1)[1]
        out.append(OsmSignNode(osm_id, key, value, lon, lat, direction, tags))
    return out
