"""Match fused signs against an OSM extract: SAME, CHANGED, NEW, and the way tags the signs imply.

All distances are metres in a local azimuthal-equidistant plane centred on the signs (the one
``geosigns.localize.fuse`` uses). For each fused sign, with radius = its ``accuracy_m`` + ``match_margin_m``:

- **SAME**: an OSM sign node within the radius whose value holds every code of the sign
  (``DE:239,1022-10`` in OSM matches a seen ``DE:239``: a missed plate is no evidence the plate is
  gone), facing the same way within ``max_facing_diff_deg`` where both directions are known; else a
  way within the radius that carries the sign's value (the wiki's section-related tagging).
- **CHANGED**: an OSM sign node within the radius with another value (``DE:240`` mapped, ``DE:241-30``
  seen): the node's ``traffic_sign`` should probably change.
- **NEW**: no OSM sign there.

Nodes are matched one-to-one, nearest pairs first (two posts close together do not share one node);
same-valued pairs are taken before other-valued ones.

**WAY_TAGS**: the way a sign governs is the nearest ``highway=*`` way ahead of the rider who reads it
— the sign's ``direction`` is where its face looks, toward the approaching rider, so "ahead" is
``direction`` + 180° — found as the way closest to a probe point ``way_ahead_m`` beyond the sign
in that direction, whose course there is within ``max_way_angle_deg`` of the riding direction (in
either drawing direction), no farther than ``way_search_m`` from the sign, and whose ``highway``
value is one the catalogue says the sign can govern. The catalogue's ``[[implies]]`` rows say which
tags that way should carry; the finding lists those the way lacks (key absent and not implied by
another tag, e.g. ``highway=cycleway`` implies ``bicycle=designated``) or contradicts (another
value). Signs governing one way give one finding per way.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from pyproj import Transformer
from shapely.geometry import LineString, Point

from geosigns.catalogue import Catalogue, WayImplication, sign_codes
from geosigns.compare.extract import OsmExtract, OsmSignNode, OsmWay, facing_deg
from geosigns.geometry import angle_diff_deg, local_transformer

STATUSES = ("SAME", "CHANGED", "NEW", "WAY_TAGS")


@dataclass(frozen=True)
class CompareConfig:
    """How close is "there" (metres, degrees)."""

    match_margin_m: float = 10.0  # added to a sign's accuracy_m: OSM positions are rough too
    default_accuracy_m: float = 5.0  # for signs without accuracy_m
    max_facing_diff_deg: float = 90.0  # OSM directions are often coarse (compass points)
    way_search_m: float = 25.0  # the governed way is at most this far from the sign
    way_ahead_m: float = 10.0  # probe point beyond the sign, in the riding direction
    max_way_angle_deg: float = 45.0  # the way runs along the riding direction, not across it
    read_margin_m: float = 200.0  # the extract is read this far around the signs


@dataclass(frozen=True)
class SeenSign:
    """A fused sign as ``compare`` needs it (from ``signs.geojson``)."""

    sign_id: int
    traffic_sign: str
    lon: float
    lat: float
    accuracy_m: float | None
    direction_deg: float | None
    first_seen: str | None = None
    last_seen: str | None = None
    frames: tuple[str, ...] = ()


@dataclass(frozen=True)
class Finding:
    """One line of the review: what was seen, what OSM has there, what to change."""

    status: str  # one of STATUSES
    traffic_sign: str  # the seen value; for WAY_TAGS the governing signs' values, ';'-joined
    sign_ids: tuple[int, ...]
    lon: float  # the sign; for WAY_TAGS the point of the way next to the sign
    lat: float
    accuracy_m: float | None
    direction_deg: float | None
    osm_type: str | None = None  # node | way
    osm_id: int | None = None
    osm_tags: Mapping[str, str] = field(default_factory=dict)
    distance_m: float | None = None  # sign → OSM object
    suggestion: str = ""
    suggested_tags: Mapping[str, str] = field(default_factory=dict)
    first_seen: str | None = None
    last_seen: str | None = None
    frames: tuple[str, ...] = ()

    @property
    def osm_ref(self) -> str | None:
        """``node/123``: OSM's object reference (also what MapRoulette and JOSM's search understand)."""
        return f"{self.osm_type}/{self.osm_id}" if self.osm_type and self.osm_id is not None else None


@dataclass(frozen=True)
class Matches:
    findings: tuple[Finding, ...]
    without_way: tuple[int, ...]  # signs that imply way tags but have no governed way in OSM


@dataclass(frozen=True)
class _Plane:
    transformer: Transformer

    def xy(self, lon: float, lat: float) -> np.ndarray:
        x, y = self.transformer.transform(lon, lat)
        return np.array([x, y])

    def line(self, coords: Sequence[tuple[float, float]]) -> LineString:
        lon, lat = np.array(coords).T
        x, y = self.transformer.transform(lon, lat)
        return LineString(np.column_stack([x, y]))

    def lonlat(self, xy: np.ndarray) -> tuple[float, float]:
        lon, lat = self.transformer.transform(xy[0], xy[1], direction="INVERSE")
        return float(lon), float(lat)


def match_signs(
    signs: Sequence[SeenSign], extract: OsmExtract, catalogue: Catalogue, cfg: CompareConfig
) -> Matches:
    """Every sign's SAME/CHANGED/NEW finding, then one WAY_TAGS finding per way that needs tags."""
    if not signs:
        return Matches((), ())
    plane = _Plane(
        local_transformer(float(np.mean([s.lat for s in signs])), float(np.mean([s.lon for s in signs])))
    )
    sign_xy = np.array([plane.xy(s.lon, s.lat) for s in signs])
    highways = extract.highways
    lines = {w.osm_id: plane.line(w.coords) for w in extract.ways if len(w.coords) >= 2}
    node_facing = _node_facings(extract.sign_nodes, highways, plane)
    node_xy = np.array([plane.xy(n.lon, n.lat) for n in extract.sign_nodes]).reshape(-1, 2)

    radius = np.array(
        [(s.accuracy_m if _finite(s.accuracy_m) else cfg.default_accuracy_m) for s in signs]
    ) + float(cfg.match_margin_m)
    dist = np.linalg.norm(sign_xy[:, None, :] - node_xy[None, :, :], axis=2)  # (signs, nodes)
    facing_ok = np.array(
        [[_same_facing(s.direction_deg, f, cfg) for f in node_facing] for s in signs], dtype=bool
    ).reshape(len(signs), len(node_facing))
    near = (dist <= radius[:, None]) & facing_ok
    same_value = np.array(
        [[_holds(n.value, s.traffic_sign) for n in extract.sign_nodes] for s in signs], dtype=bool
    ).reshape(near.shape)

    node_of: dict[int, int] = _assign(dist, near & same_value, {})
    way_of: dict[int, tuple[OsmWay, float]] = {}
    for i, s in enumerate(signs):
        if i in node_of:
            continue
        carriers = [
            (lines[w.osm_id].distance(Point(sign_xy[i])), w)
            for w in extract.sign_ways
            if _holds(w.tags["traffic_sign"], s.traffic_sign)
        ]
        carriers = [(d, w) for d, w in carriers if d <= radius[i]]
        if carriers:
            d, w = min(carriers, key=lambda c: c[0])
            way_of[i] = (w, d)
    taken = set(node_of.values())
    free = near.copy()
    free[list(node_of) + list(way_of), :] = False
    free[:, list(taken)] = False
    changed_of = _assign(dist, free, {})

    findings: list[Finding] = []
    for i, s in enumerate(signs):
        if i in node_of:
            n = extract.sign_nodes[node_of[i]]
            findings.append(_finding("SAME", s, "node", n.osm_id, n.tags, float(dist[i, node_of[i]])))
        elif i in way_of:
            w, d = way_of[i]
            findings.append(_finding("SAME", s, "way", w.osm_id, w.tags, d))
        elif i in changed_of:
            n = extract.sign_nodes[changed_of[i]]
            value = _osm_value(s.traffic_sign)
            findings.append(
                _finding(
                    "CHANGED",
                    s,
                    "node",
                    n.osm_id,
                    n.tags,
                    float(dist[i, changed_of[i]]),
                    suggestion=f"change {n.key}={n.value} → {value} (check the sign on the photos)",
                    suggested_tags={n.key: value},
                )
            )
        else:
            findings.append(
                _finding(
                    "NEW",
                    s,
                    suggestion=f"add a node traffic_sign={_osm_value(s.traffic_sign)} at the post",
                    suggested_tags={"traffic_sign": _osm_value(s.traffic_sign)},
                )
            )
    way_findings, without_way = _way_tags(signs, sign_xy, highways, lines, catalogue, plane, cfg)
    return Matches(tuple(findings + way_findings), tuple(without_way))


# --- signs and sign nodes --------------------------------------------------------------------------


def _assign(dist: np.ndarray, allowed: np.ndarray, out: dict[int, int]) -> dict[int, int]:
    """Greedy one-to-one pairs (sign → node), nearest first, among ``allowed``."""
    pairs = np.argwhere(allowed)
    used_signs, used_nodes = set(out), set(out.values())
    for i, j in sorted(pairs.tolist(), key=lambda p: dist[p[0], p[1]]):
        if i not in used_signs and j not in used_nodes:
            out[i] = j
            used_signs.add(i)
            used_nodes.add(j)
    return out


def _holds(osm_value: str, seen: str) -> bool:
    """Does the OSM value name every code of the seen sign?"""
    return set(sign_codes(seen)) <= set(sign_codes(osm_value))


def _osm_value(seen: str) -> str:
    from geosigns.export.osm import osm_traffic_sign

    return osm_traffic_sign(seen)


def _same_facing(seen_deg: float | None, osm_deg: float | None, cfg: CompareConfig) -> bool:
    if seen_deg is None or not _finite(seen_deg) or osm_deg is None:
        return True
    return bool(angle_diff_deg(seen_deg, osm_deg) <= cfg.max_facing_diff_deg)


def _node_facings(
    nodes: Sequence[OsmSignNode], highways: Sequence[OsmWay], plane: _Plane
) -> list[float | None]:
    """Compass direction each sign node faces; ``forward``/``backward`` from the way it is part of.

    A sign for traffic moving along the way (forward) faces against the way's drawing direction."""
    wanted = {n.osm_id for n in nodes if (n.direction or "").strip().lower() in {"forward", "backward"}}
    course: dict[int, float] = {}
    for way in highways:
        for k, ref in enumerate(way.node_ids):
            if ref in wanted and ref not in course and len(way.coords) == len(way.node_ids):
                a = way.coords[max(k - 1, 0)]
                b = way.coords[min(k + 1, len(way.coords) - 1)]
                course[ref] = _bearing_deg(plane.xy(*a), plane.xy(*b))
    out: list[float | None] = []
    for n in nodes:
        word = (n.direction or "").strip().lower()
        if word in {"forward", "backward"}:
            c = course.get(n.osm_id)
            out.append(None if c is None else (c + (180.0 if word == "forward" else 0.0)) % 360.0)
        else:
            out.append(facing_deg(n.direction))
    return out


def _finding(
    status: str,
    sign: SeenSign,
    osm_type: str | None = None,
    osm_id: int | None = None,
    osm_tags: Mapping[str, str] | None = None,
    distance_m: float | None = None,
    *,
    suggestion: str = "",
    suggested_tags: Mapping[str, str] | None = None,
) -> Finding:
    return Finding(
        status=status,
        traffic_sign=sign.traffic_sign,
        sign_ids=(sign.sign_id,),
        lon=sign.lon,
        lat=sign.lat,
        accuracy_m=sign.accuracy_m,
        direction_deg=sign.direction_deg,
        osm_type=osm_type,
        osm_id=osm_id,
        osm_tags=dict(osm_tags or {}),
        distance_m=None if distance_m is None else round(distance_m, 2),
        suggestion=suggestion,
        suggested_tags=dict(suggested_tags or {}),
        first_seen=sign.first_seen,
        last_seen=sign.last_seen,
        frames=sign.frames,
    )


# --- the governed way and its tags -----------------------------------------------------------------


def governed_way(
    sign_xy: np.ndarray,
    direction_deg: float | None,
    highways: Sequence[OsmWay],
    lines: Mapping[int, LineString],
    allowed: set[str] | None,
    cfg: CompareConfig,
) -> tuple[OsmWay, np.ndarray, float] | None:
    """(way, the point of the way next to the sign, its distance) for the way the sign governs, or None."""
    travel = None if not _finite(direction_deg) else (float(direction_deg) + 180.0) % 360.0  # type: ignore[arg-type]
    ahead = (
        sign_xy
        if travel is None
        else sign_xy
        + cfg.way_ahead_m * np.array([math.sin(math.radians(travel)), math.cos(math.radians(travel))])
    )
    here, probe = Point(sign_xy), Point(ahead)
    best: tuple[float, OsmWay, float] | None = None
    for way in highways:
        if allowed and way.tags.get("highway") not in allowed:
            continue
        line = lines[way.osm_id]
        d_sign = line.distance(here)
        if d_sign > cfg.way_search_m:
            continue
        s = line.project(probe)
        if travel is not None:
            a = np.array(line.interpolate(max(s - 2.0, 0.0)).coords[0])
            b = np.array(line.interpolate(min(s + 2.0, line.length)).coords[0])
            if np.allclose(a, b):
                continue
            off = float(angle_diff_deg(_bearing_deg(a, b), travel))
            if min(off, 180.0 - off) > cfg.max_way_angle_deg:
                continue
        score = line.interpolate(s).distance(probe)
        if best is None or score < best[0]:
            best = (score, way, d_sign)
    if best is None:
        return None
    _, way, d_sign = best
    line = lines[way.osm_id]
    point = np.array(line.interpolate(line.project(here)).coords[0])
    return way, point, d_sign


def missing_tags(
    way_tags: Mapping[str, str], rows: Sequence[WayImplication]
) -> list[tuple[str, str | None, str]]:
    """(key, current value or None, implied value) for each implied tag the way lacks or contradicts."""
    out = []
    for row in rows:
        current = way_tags.get(row.key)
        if current == row.value:
            continue
        if current is None and any(
            way_tags.get(k) == v for k, _, v in (t.partition("=") for t in row.implied_by)
        ):
            continue
        out.append((row.key, current, row.value))
    return out


def _allowed_highways(rows: Sequence[WayImplication]) -> set[str] | None:
    sets = [set(r.highways) for r in rows if r.highways]
    if not sets:
        return None
    common = set.intersection(*sets)
    return common or set.union(*sets)


@dataclass
class _WayNeeds:
    way: OsmWay
    point_xy: np.ndarray
    distance_m: float
    signs: list[SeenSign] = field(default_factory=list)
    changes: dict[tuple[str, str], str | None] = field(default_factory=dict)  # (key, value) → current


def _way_tags(
    signs: Sequence[SeenSign],
    sign_xy: np.ndarray,
    highways: Sequence[OsmWay],
    lines: Mapping[int, LineString],
    catalogue: Catalogue,
    plane: _Plane,
    cfg: CompareConfig,
) -> tuple[list[Finding], list[int]]:
    needs: dict[int, _WayNeeds] = {}
    without_way: list[int] = []
    for i, s in enumerate(signs):
        rows = catalogue.implied_way_tags(s.traffic_sign)
        if not rows:
            continue
        found = governed_way(sign_xy[i], s.direction_deg, highways, lines, _allowed_highways(rows), cfg)
        if found is None:
            without_way.append(s.sign_id)
            continue
        way, point, d = found
        lacking = missing_tags(way.tags, rows)
        if not lacking:
            continue
        entry = needs.setdefault(way.osm_id, _WayNeeds(way, point, d))
        if d < entry.distance_m:  # the finding sits where the nearest governing sign is
            entry.point_xy, entry.distance_m = point, d
        entry.signs.append(s)
        for key, current, value in lacking:
            entry.changes.setdefault((key, value), current)
    findings = []
    for entry in needs.values():
        findings.append(_way_finding(entry, plane))
    return findings, without_way


def _way_finding(entry: _WayNeeds, plane: _Plane) -> Finding:
    lon, lat = plane.lonlat(entry.point_xy)
    steps = [
        f"add {key}={value}" if current is None else f"change {key}={current} → {value}"
        for (key, value), current in entry.changes.items()
    ]
    suggested: dict[str, str] = {}
    for key, value in entry.changes:
        suggested.setdefault(key, value)  # signs disagreeing on a key: the nearest sign's first
    values = list(dict.fromkeys(s.traffic_sign for s in entry.signs))
    highway = entry.way.tags.get("highway", "?")
    seen = sorted(entry.signs, key=lambda s: s.first_seen or "")
    accuracies = [s.accuracy_m for s in entry.signs if _finite(s.accuracy_m)]
    return Finding(
        status="WAY_TAGS",
        traffic_sign=";".join(values),
        sign_ids=tuple(s.sign_id for s in entry.signs),
        lon=lon,
        lat=lat,
        accuracy_m=min(accuracies) if accuracies else None,  # type: ignore[type-var]
        direction_deg=entry.signs[0].direction_deg,
        osm_type="way",
        osm_id=entry.way.osm_id,
        osm_tags=dict(entry.way.tags),
        distance_m=round(entry.distance_m, 2),
        suggestion=f"way {entry.way.osm_id} (highway={highway}), governed by {', '.join(values)}: "
        + "; ".join(steps),
        suggested_tags=suggested,
        first_seen=seen[0].first_seen,
        last_seen=max((s.last_seen or "" for s in entry.signs), default="") or None,
        frames=tuple(dict.fromkeys(f for s in seen for f in s.frames)),
    )


def _bearing_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Compass bearing from a to b in the local plane (x east, y north)."""
    return float(math.degrees(math.atan2(b[0] - a[0], b[1] - a[1])) % 360.0)


def _finite(value: object) -> bool:
    try:
        return value is not None and math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False
