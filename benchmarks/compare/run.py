"""How well does ``geosigns compare`` tell what OSM is missing? Precision and recall per finding type.

Simulated tours (``geosigns.simulate``) have known sign posts. From that truth this script derives an
"OSM" extract per tour:

- the road: the true camera track (``truth_track.csv``), extended 100 m at both ends, cut into one
  ``highway=*`` way per sign post, from the post to the next one (the section the sign governs), with
  the highway value and every tag the catalogue says the post's sign implies (``[[implies]]``);
- a ``traffic_sign`` node per post (true value and facing, position jittered by ``--node-jitter-m``),
  except that some posts are **removed** (expect NEW) and some get another main sign (expect CHANGED);
  the rest expect SAME;
- on some ways one implied tag is **dropped** (or, for ``highway=pedestrian``, the highway changed):
  expect WAY_TAGS for that way.

Two sources of fused signs are scored against it: the true boxes of every frame through ``localize``
(what compare does with near-perfect detections: only GPS and geometry errors), and the full
``geosigns process`` with the shipped model (what a mapper gets). A SAME/CHANGED/NEW finding is
correct when its sign lies within ``--match-m`` of a post whose expected status it names (each post
counts once); a WAY_TAGS finding when it names a way whose tag was dropped and suggests that tag.

    python benchmarks/compare/run.py [--tours 4] [--frames 100] [--skip-process]

Writes results.json and results.md next to this script (a few minutes on 2 CPU cores, most of it
detection). Needs nothing from ../shared.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import geopandas as gpd
import numpy as np
import pandas as pd
from shapely.geometry import LineString, Point
from shapely.ops import substring

from geosigns.catalogue import Catalogue, load_catalogue
from geosigns.compare import compare_outputs
from geosigns.compare.match import missing_tags
from geosigns.export.geojson import write_geojson
from geosigns.geometry import local_transformer
from geosigns.ingest import load_tour, load_tour_config
from geosigns.localize import localize
from geosigns.pipeline import process
from geosigns.provenance import git_revision
from geosigns.records import DETECTION_COLUMNS
from geosigns.simulate import SimulationConfig, simulate_tour

HERE = Path(__file__).resolve().parent
HIGHWAY_FOR = {  # the highway value a way governed by this main sign has in the derived extract
    "DE:237": "cycleway",
    "DE:239": "footway",
    "DE:240": "path",
    "DE:241-30": "path",
    "DE:241-31": "path",
    "DE:242.1": "pedestrian",
    "DE:244.1": "residential",
    "DE:267": "residential",
}
STATUSES = ("SAME", "CHANGED", "NEW", "WAY_TAGS")


@dataclass(frozen=True)
class Truth:
    """What the derived extract holds and what compare should find."""

    expected: dict[int, str]  # post_id → SAME | CHANGED | NEW
    posts_xy: dict[int, np.ndarray]  # local metres
    dropped: dict[int, str]  # way id → the key whose tag was dropped or contradicted
    transformer: Any


def posts_of(tour: Path) -> pd.DataFrame:
    truth = gpd.read_file(tour / "ground_truth.geojson", engine="pyogrio")
    posts = truth.groupby("post_id").agg(
        value=("post_traffic_sign", "first"),
        direction=("direction", "first"),
        lon=("geometry", lambda g: g.iloc[0].x),
        lat=("geometry", lambda g: g.iloc[0].y),
    )
    return posts.reset_index()


def road_line(tour: Path, transformer: Any) -> LineString:
    track = pd.read_csv(tour / "truth_track.csv")
    x, y = transformer.transform(track["lon"].to_numpy(), track["lat"].to_numpy())
    xy = np.column_stack([x, y])
    keep = np.r_[True, np.linalg.norm(np.diff(xy, axis=0), axis=1) > 0.05]
    xy = xy[keep]
    head = xy[0] - 100.0 * _unit(xy[1] - xy[0])
    tail = xy[-1] + 100.0 * _unit(xy[-1] - xy[-2])
    return LineString(np.vstack([head, xy, tail]))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def derive_extract(
    tour: Path, path: Path, catalogue: Catalogue, rng: np.random.Generator, args: argparse.Namespace
) -> Truth:
    """Write the tour's "OSM" extract to ``path``; return what compare should find in it."""
    posts = posts_of(tour)
    transformer = local_transformer(float(posts["lat"].mean()), float(posts["lon"].mean()))
    road = road_line(tour, transformer)
    xy = {
        int(p.post_id): np.array(transformer.transform(p.lon, p.lat))
        for p in posts.itertuples()  # type: ignore[attr-defined]
    }
    along = {pid: road.project(Point(v)) for pid, v in xy.items()}
    order = sorted(along, key=along.__getitem__)
    mains = [s.code for s in catalogue.signs if s.kind == "main" and s.code in HIGHWAY_FOR]
    value = dict(zip(posts["post_id"].astype(int), posts["value"], strict=True))
    direction = dict(zip(posts["post_id"].astype(int), posts["direction"], strict=True))

    root = ET.Element("osm", version="0.6", generator="benchmarks/compare/run.py")
    (west, south), (east, north) = (
        transformer.transform(*corner, direction="INVERSE")
        for corner in (np.array(road.bounds[:2]) - 500.0, np.array(road.bounds[2:]) + 500.0)
    )
    ET.SubElement(root, "bounds", minlon=f"{west}", minlat=f"{south}", maxlon=f"{east}", maxlat=f"{north}")
    next_node = [1]

    def node(x: float, y: float, tags: Mapping[str, str] | None = None) -> int:
        lon, lat = transformer.transform(x, y, direction="INVERSE")
        osm_id = next_node[0]
        next_node[0] += 1
        el = ET.SubElement(root, "node", id=str(osm_id), version="1", lat=f"{lat:.8f}", lon=f"{lon:.8f}")
        for k, v in (tags or {}).items():
            ET.SubElement(el, "tag", k=k, v=v)
        return osm_id

    ways: list[tuple[int, list[int], dict[str, str]]] = []
    dropped: dict[int, str] = {}
    cuts = [0.0, *(along[p] for p in order), road.length]
    governing = [None, *order]
    for k, (start, end, pid) in enumerate(zip(cuts[:-1], cuts[1:], governing, strict=True)):
        if end - start < 0.5:
            continue
        piece = substring(road, start, end)
        refs = [node(x, y) for x, y in piece.coords]
        main = value[pid].split(",")[0] if pid is not None else None
        tags = {"highway": HIGHWAY_FOR.get(main or "", "residential")}
        if pid is not None:
            for row in catalogue.implied_way_tags(value[pid]):
                tags[row.key] = row.value
            rows = catalogue.implied_way_tags(value[pid])
            droppable = [r for r in rows if missing_tags(_without(tags, r.key), [r])]
            if droppable and rng.random() < args.drop_share:
                row = droppable[int(rng.integers(len(droppable)))]
                tags = _without(tags, row.key)
                dropped[1000 + k] = row.key
        ways.append((1000 + k, refs, tags))

    expected: dict[int, str] = {}
    for pid in order:
        draw = rng.random()
        if draw < args.remove_share:
            expected[pid] = "NEW"
            continue
        shown = value[pid]
        if draw < args.remove_share + args.change_share:
            main = shown.split(",")[0]
            shown = str(rng.choice([c for c in mains if c != main]))
            expected[pid] = "CHANGED"
        else:
            expected[pid] = "SAME"
        x, y = xy[pid] + rng.normal(0.0, args.node_jitter_m, 2)
        node(x, y, {"traffic_sign": shown, "direction": str(round(direction[pid]) % 360)})
    for osm_id, refs, tags in ways:
        el = ET.SubElement(root, "way", id=str(osm_id), version="1")
        for ref in refs:
            ET.SubElement(el, "nd", ref=str(ref))
        for k, v in tags.items():
            ET.SubElement(el, "tag", k=k, v=v)
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)
    return Truth(expected, xy, dropped, transformer)


def _without(tags: Mapping[str, str], key: str) -> dict[str, str]:
    """The tags with ``key`` gone; for highway=* a contradicting value instead (a way needs one)."""
    out = dict(tags)
    if key == "highway":
        out["highway"] = "residential" if out.get("highway") != "residential" else "service"
    else:
        out.pop(key, None)
    return out


def score(review: dict[str, Any], signs: gpd.GeoDataFrame, truth: Truth, match_m: float) -> dict[str, Any]:
    """tp/fp/fn per status for one tour."""
    counts = {s: {"tp": 0, "fp": 0, "fn": 0} for s in STATUSES}
    sign_xy = {
        int(sid): np.array(truth.transformer.transform(g.x, g.y))
        for sid, g in zip(signs["sign_id"], signs.geometry, strict=True)
    }
    post_ids = list(truth.posts_xy)
    post_xy = np.array([truth.posts_xy[p] for p in post_ids]).reshape(-1, 2)
    credited: set[int] = set()
    found_ways: set[int] = set()
    detected: set[int] = set()
    false: list[str] = []
    for feature in review["features"]:
        p = feature["properties"]
        status = p["status"]
        if status == "WAY_TAGS":
            way_id = int(p["osm_id"].split("/")[1])
            key = truth.dropped.get(way_id)
            suggested = json.loads(p["suggested_tags"])
            if key is not None and key in suggested and way_id not in found_ways:
                counts[status]["tp"] += 1
                found_ways.add(way_id)
            else:
                counts[status]["fp"] += 1
                false.append(f"WAY_TAGS {p['suggestion']} (dropped: {truth.dropped.get(way_id)})")
            continue
        xy = sign_xy[int(p["sign_ids"][0])]
        d = np.linalg.norm(post_xy - xy, axis=1) if len(post_xy) else np.array([])
        post = post_ids[int(np.argmin(d))] if len(d) and d.min() <= match_m else None
        if post is not None:
            detected.add(post)
        if post is not None and post not in credited and truth.expected[post] == status:
            counts[status]["tp"] += 1
            credited.add(post)
        else:
            counts[status]["fp"] += 1
            why = "no post near" if post is None else f"post {post} expects {truth.expected[post]}"
            false.append(f"{status} {p['traffic_sign']}: {why}")
    for post, status in truth.expected.items():
        if post not in credited:
            counts[status]["fn"] += 1
    counts["WAY_TAGS"]["fn"] += len(set(truth.dropped) - found_ways)
    return {
        "counts": counts,
        "posts": len(truth.expected),
        "posts_detected": len(detected),
        "fused_signs": len(signs),
        "ways_dropped": len(truth.dropped),
        "false_findings": false,
    }


def summarize(per_tour: list[dict[str, Any]]) -> dict[str, Any]:
    total = {s: {"tp": 0, "fp": 0, "fn": 0} for s in STATUSES}
    for tour in per_tour:
        for s in STATUSES:
            for k in ("tp", "fp", "fn"):
                total[s][k] += tour["counts"][s][k]
    out: dict[str, Any] = {}
    for s, c in total.items():
        found, expected = c["tp"] + c["fp"], c["tp"] + c["fn"]
        out[s] = {
            **c,
            "precision": round(c["tp"] / found, 3) if found else None,
            "recall": round(c["tp"] / expected, 3) if expected else None,
        }
    out["posts"] = sum(t["posts"] for t in per_tour)
    out["posts_detected"] = sum(t["posts_detected"] for t in per_tour)
    out["fused_signs"] = sum(t["fused_signs"] for t in per_tour)
    out["ways_dropped"] = sum(t["ways_dropped"] for t in per_tour)
    return out


def true_box_signs(tour: Path, out: Path, catalogue: Catalogue) -> None:
    """Fused signs from the true boxes of every frame (no detector, no motion filter)."""
    boxes = pd.read_csv(tour / "truth_detections.csv", dtype={"file": str, "class": str})
    cfg = load_tour_config(tour).localize
    _, signs = localize(load_tour(tour), boxes[list(DETECTION_COLUMNS)], catalogue, cfg)
    out.mkdir(parents=True, exist_ok=True)
    write_geojson(signs, out / "signs.geojson")


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tours", type=int, default=4)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--sign-spacing-m", type=float, default=25.0)
    parser.add_argument("--remove-share", type=float, default=0.25, help="posts left out of OSM (NEW)")
    parser.add_argument("--change-share", type=float, default=0.2, help="posts with another value (CHANGED)")
    parser.add_argument("--drop-share", type=float, default=0.4, help="ways with one implied tag dropped")
    parser.add_argument("--node-jitter-m", type=float, default=1.5, help="OSM node position error (sigma)")
    parser.add_argument("--match-m", type=float, default=10.0, help="fused sign ↔ true post")
    parser.add_argument("--skip-process", action="store_true", help="only the true-box variant (fast)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    catalogue = load_catalogue()
    rng = np.random.default_rng(args.seed)
    variants = ["true_boxes"] + ([] if args.skip_process else ["shipped_model"])
    per: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
    timing: dict[str, float] = {v: 0.0 for v in ["simulate", *variants]}
    with tempfile.TemporaryDirectory(prefix="geosigns-compare-bench-") as folder:
        work = Path(folder)
        for i in range(args.tours):
            tour = work / f"tour{i}"
            started = time.perf_counter()
            simulate_tour(
                tour, SimulationConfig(seed=100 + i, n_frames=args.frames, sign_spacing_m=args.sign_spacing_m)
            )
            timing["simulate"] += time.perf_counter() - started
            truth = derive_extract(tour, work / f"tour{i}.osm", catalogue, rng, args)
            for variant in variants:
                started = time.perf_counter()
                out = work / f"{variant}{i}"
                if variant == "true_boxes":
                    true_box_signs(tour, out, catalogue)
                else:
                    process([tour], out)
                result = compare_outputs(out, work / f"tour{i}.osm", out / "review")
                timing[variant] += time.perf_counter() - started
                review = json.loads((out / "review" / "review.geojson").read_text(encoding="utf-8"))
                signs = gpd.read_file(out / "signs.geojson", engine="pyogrio")
                per[variant].append(score(review, signs, truth, args.match_m))
                print(f"tour {i} {variant}: {result.counts}", file=sys.stderr)
    results = {
        "revision": git_revision(),
        "command": "python benchmarks/compare/run.py " + " ".join(sys.argv[1:]),
        "settings": {k: v for k, v in vars(args).items()},
        "seconds": {k: round(v, 1) for k, v in timing.items()},
        "variants": {v: summarize(rows) for v, rows in per.items()},
        "per_tour": per,
    }
    (HERE / "results.json").write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    (HERE / "results.md").write_text(markdown(results), encoding="utf-8")
    print(markdown(results))
    return 0


def markdown(results: dict[str, Any]) -> str:
    s = results["settings"]
    lines = [
        "# geosigns compare on simulated tours",
        "",
        f"`{results['command']}` — revision {results['revision']}",
        "",
        f"{s['tours']} simulated tours of {s['frames']} frames (signs every ~{s['sign_spacing_m']:g} m), an "
        f"extract derived from the true posts: {s['remove_share']:.0%} of the posts removed (expect NEW), "
        f"{s['change_share']:.0%} given another main sign (CHANGED), the rest kept (SAME); on "
        f"{s['drop_share']:.0%} of the signed ways one implied tag dropped (WAY_TAGS); OSM nodes "
        f"jittered by σ = {s['node_jitter_m']:g} m. A finding is correct when its sign is within "
        f"{s['match_m']:g} m of a post expecting that status (each post once), or names a way whose "
        "dropped tag it suggests.",
        "",
        "| fused signs from | finding | precision | recall | tp | fp | fn |",
        "|---|---|---|---|---|---|---|",
    ]
    for variant, summary in results["variants"].items():
        for status in STATUSES:
            c = summary[status]
            p = "—" if c["precision"] is None else f"{c['precision']:.2f}"
            r = "—" if c["recall"] is None else f"{c['recall']:.2f}"
            lines.append(f"| {variant} | {status} | {p} | {r} | {c['tp']} | {c['fp']} | {c['fn']} |")
    lines.append("")
    for variant, summary in results["variants"].items():
        lines.append(
            f"- {variant}: {summary['posts']} posts, {summary['posts_detected']} with a fused sign within "
            f"{s['match_m']:g} m, {summary['fused_signs']} fused signs, {summary['ways_dropped']} ways "
            f"with a dropped tag; {results['seconds'][variant]:.0f} s"
        )
    lines += ["", "False findings:", ""]
    for variant in results["variants"]:
        false = [f for tour in results["per_tour"][variant] for f in tour["false_findings"]]
        kinds: dict[str, int] = {}
        for f in false:
            kind = f.split(" ", 1)[0] + (" (no post near)" if "no post near" in f else "")
            kinds[kind] = kinds.get(kind, 0) + 1
        lines.append(f"- {variant}: " + (", ".join(f"{k} {n}" for k, n in sorted(kinds.items())) or "none"))
        if len(false) <= 8:
            lines += [f"  - {f}" for f in false]
    lines += [
        "",
        "Recall of the shipped-model variant is bounded by detection: a post the detector never finds (or "
        "the motion filter drops every frame of) gives no finding at all. Its false findings are false "
        "or misclassified detections: extra fused signs beside a true post (the node matches one sign, the "
        "others read NEW), signs where there is none (NEW, no post near), a wrong class next to a true node "
        "(CHANGED). That is "
        "why every finding needs a human check on the photos. With true boxes a false finding can still be "
        "a duplicate fused sign of one post (the second reads NEW) or a WAY_TAGS of signs 17-30 m apart, "
        "where the 10 m probe for the governed way lands on the neighbouring post's section (real sections "
        "are longer); the list above gives this run's.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
