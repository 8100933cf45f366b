"""A season of rides of one route fused: does every sign stay one sign, and how does fusion's time grow?

A commuter who passes the same signs every day fuses many rides (``geosigns process TOUR...``). Each
route is simulated once (true boxes, no images; synthetic routes plus the real SimRa rides in
../shared/data/rides/simra with the Mapillary sign positions, read-only shared data — without it,
synthetic routes only), then re-noised N times with the simulator-like GPS error
(``accuracy.renoise``, a new seed per ride), and the first N rides are projected and fused together for
each N. Per N: fused signs per true main sign (a sign split across rides counts twice), fused signs of
no true sign, median error and the share inside ``accuracy_m`` (nearest fused sign of the class within
15 m), and fusion's wall time per ride as a ratio to one ride's in the same run (times are this
machine's; the ratio is what carries).

``--compare`` also fuses each N with session 22's rules, in the same process: complete linkage between
tours (every pair of a sign's tours within the gate) and BLAS on as many threads as it has.

    python benchmarks/localization/season.py [--seeds 3] [--frames 600] [--rides 1,2,4,8,16,32]
        [--compare] [--out benchmarks/localization]

Writes season.md and season.json. About 15 minutes on 2 cores with ``--compare`` at the defaults.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import geopandas as gpd
import numpy as np
import pandas as pd
from accuracy import CONDITIONS, renoise, routes  # accuracy.py beside this script
from threadpoolctl import threadpool_limits

from geosigns.catalogue import load_catalogue
from geosigns.config import LocalizeConfig
from geosigns.errors import GeosignsError
from geosigns.ingest import load_tour
from geosigns.localize import project_tour
from geosigns.localize.project import geodesic_distance_m
from geosigns.provenance import git_revision
from geosigns.records import CRS
from geosigns.simulate import simulate_tour

HERE = Path(__file__).resolve().parent
MATCH_M = 15.0
fuse_module = importlib.import_module("geosigns.localize.fuse")


@contextmanager
def session22_rules() -> Iterator[None]:
    """Complete linkage between tours and BLAS unlimited: fusion as it was before session 23."""
    cluster = fuse_module._cluster

    def complete(*args: Any) -> np.ndarray:
        return cluster(*args[:4], "complete")

    fuse_module._cluster = complete
    try:
        with threadpool_limits(None):
            yield
    finally:
        fuse_module._cluster = cluster


def fuse_as(rule: str) -> Callable[[gpd.GeoDataFrame, Any, LocalizeConfig], tuple[Any, Any]]:
    if rule == "shipped":
        return fuse_module.fuse

    def old(obs: gpd.GeoDataFrame, catalogue: Any, cfg: LocalizeConfig) -> tuple[Any, Any]:
        with session22_rules():
            return fuse_module._fuse(obs, catalogue, cfg)

    return old


def score(signs: gpd.GeoDataFrame, truth: gpd.GeoDataFrame) -> dict[str, Any]:
    """Each fused sign to the nearest true main sign of its class within 15 m."""
    main = signs["traffic_sign"].str.split(",").str[0]
    matched, errors, held = [], [], []
    for geom, code, acc in zip(signs.geometry, main, signs["accuracy_m"], strict=True):
        same = truth.loc[truth["traffic_sign"] == code]
        if same.empty:
            matched.append(-1)
            continue
        d = geodesic_distance_m(geom.y, geom.x, same.geometry.y, same.geometry.x)
        k = int(np.argmin(d))
        matched.append(int(same.iloc[k]["sign_id"]) if d[k] <= MATCH_M else -1)
        if d[k] <= MATCH_M:
            errors.append(float(d[k]))
            held.append(float(d[k]) <= float(acc))
    ids = pd.Series(matched)
    per_true = ids[ids >= 0].value_counts()
    return {
        "true_signs": len(truth),
        "found": len(per_true),
        "extra": int((per_true - 1).sum()),  # fused signs beyond the first of a true sign
        "unmatched": int((ids < 0).sum()),
        "errors_m": errors,
        "held": held,
    }


def run_route(k: int, route: Path, counts: list[int], rules: list[str], tmp: Path) -> list[dict[str, Any]]:
    catalogue, cfg = load_catalogue(), LocalizeConfig()
    detections = pd.read_csv(route / "truth_detections.csv", dtype={"file": str, "class": str})
    truth = gpd.read_file(route / "ground_truth.geojson")
    if truth.empty or detections.empty:
        print(f"note: route {k} has no sign in view; skipped", file=sys.stderr)
        return []
    truth = truth.loc[(truth["kind"] == "main") & truth["sign_id"].isin(set(detections["sign_id"]))]
    boxes = detections.drop(columns=["sign_id"])
    observations = []
    for j in range(max(counts)):
        ride = tmp / f"route{k}-ride{j}"
        renoise(route, ride, CONDITIONS[0], seed=7000 + 100 * k + j)
        observations.append(project_tour(load_tour(ride), boxes, catalogue, cfg))
    rows = []
    for n in counts:
        obs = gpd.GeoDataFrame(pd.concat(observations[:n], ignore_index=True), crs=CRS)
        for rule in rules:
            started = time.perf_counter()
            _, signs = fuse_as(rule)(obs, catalogue, cfg)
            wall_s = time.perf_counter() - started
            rows.append({"route": k, "rides": n, "rule": rule, "fuse_s": wall_s, **score(signs, truth)})
            print(f"route {k}, {n} rides, {rule}: {len(signs)} signs, {wall_s:.1f} s", file=sys.stderr)
    return rows


def summary(rows: list[dict[str, Any]], counts: list[int], rules: list[str]) -> list[dict[str, Any]]:
    table = pd.DataFrame(rows)
    one = table.loc[table["rides"] == 1].groupby("rule")["fuse_s"].sum()
    out = []
    for rule in rules:
        for n in counts:
            part = table.loc[(table["rule"] == rule) & (table["rides"] == n)]
            errors = np.concatenate([np.asarray(e, dtype=float) for e in part["errors_m"]])
            held = np.concatenate([np.asarray(h, dtype=bool) for h in part["held"]])
            true_signs = int(part["true_signs"].sum())
            out.append(
                {
                    "rule": rule,
                    "rides": n,
                    "true_signs": true_signs,
                    "found": int(part["found"].sum()),
                    "extra": int(part["extra"].sum()),
                    "extra_rate": round(float(part["extra"].sum()) / max(true_signs, 1), 4),
                    "unmatched": int(part["unmatched"].sum()),
                    "median_error_m": round(float(np.median(errors)), 3) if len(errors) else None,
                    "held": round(float(held.mean()), 3) if len(held) else None,
                    "fuse_s": round(float(part["fuse_s"].sum()), 2),
                    "time_per_ride_vs_one": round(float(part["fuse_s"].sum()) / n / float(one[rule]), 2),
                }
            )
    return out


def markdown(r: dict[str, Any]) -> str:
    names = {
        "shipped": "shipped (average linkage between tours, BLAS on 1 thread)",
        "session22": "session 22 (complete linkage, BLAS unlimited)",
    }
    lines = [
        "# A season of rides of one route fused (season.py)",
        "",
        f"`{r['command']}` at git {r['git_revision']}: {r['routes']} routes × {r['frames']} frames (synthetic"
        " + the real SimRa rides with Mapillary sign positions), true boxes, each ride re-noised with the"
        " simulator-like GPS error; default LocalizeConfig. *extra*: fused signs beyond the first of a true"
        " sign (a sign split across rides); *time per ride*: fusion's wall time / rides, as a ratio to one"
        " ride's in the same run (one ride of all routes took "
        + ", ".join(f"{names[k].split(' (')[0]} {v:.1f} s" for k, v in r["one_ride_s"].items())
        + ").",
        "",
        "| rule | rides | true signs | found | extra (rate) | fused signs of no true sign | median error [m] "
        "| inside `accuracy_m` | fusion time [s] | time per ride vs one ride |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in r["rows"]:
        lines.append(
            f"| {names[row['rule']]} | {row['rides']} | {row['true_signs']} | {row['found']} | "
            f"{row['extra']} ({row['extra_rate']:.1%}) | {row['unmatched']} | {row['median_error_m']} | "
            f"{row['held']:.0%} | {row['fuse_s']} | {row['time_per_ride_vs_one']}× |"
        )
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=3, help="synthetic routes (plus each real ride)")
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--rides", default="1,2,4,8,16,32", help="numbers of rides fused, comma-separated")
    parser.add_argument("--compare", action="store_true", help="also fuse with session 22's rules")
    parser.add_argument("--out", type=Path, default=HERE)
    args = parser.parse_args()
    counts = sorted({int(x) for x in args.rides.split(",")} | {1})
    rules = ["shipped", "session22"] if args.compare else ["shipped"]
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        for k, sim in enumerate(routes(args.seeds, args.frames)):
            route = tmp / f"route{k}"
            try:
                simulate_tour(route, sim)
            except GeosignsError as exc:  # a short real ride: as many frames as it lasts
                print(f"note: {exc}; using 290 frames", file=sys.stderr)
                simulate_tour(route, dataclasses.replace(sim, n_frames=290), force=True)
            rows += run_route(k, route, counts, rules, tmp)
    table = summary(rows, counts, rules)
    result = {
        "command": "python benchmarks/localization/season.py " + " ".join(sys.argv[1:]),
        "git_revision": git_revision(),
        "routes": len({row["route"] for row in rows}),
        "frames": args.frames,
        "one_ride_s": {
            rule: round(sum(x["fuse_s"] for x in rows if x["rides"] == 1 and x["rule"] == rule), 2)
            for rule in rules
        },
        "rows": table,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "season.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / "season.md").write_text(markdown(result))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
