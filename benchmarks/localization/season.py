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

The script runs on older checkouts too (it uses the library's public API only): copied into a checkout
of session 22 (git d823b4b) it gave ``season-session22.md``.

    python benchmarks/localization/season.py [--seeds 3] [--frames 600] [--rides 1,2,4,8,16,32]
        [--out benchmarks/localization] [--name season]

Writes season.md and season.json (``--name``). About 8 minutes on 2 cores at the defaults.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import geopandas as gpd
import numpy as np
import pandas as pd
from accuracy import CONDITIONS, renoise, routes  # accuracy.py beside this script

from geosigns.catalogue import load_catalogue
from geosigns.config import LocalizeConfig
from geosigns.errors import GeosignsError
from geosigns.ingest import load_tour
from geosigns.localize import fuse, project_tour
from geosigns.localize.project import geodesic_distance_m
from geosigns.provenance import git_revision
from geosigns.records import CRS
from geosigns.simulate import simulate_tour

HERE = Path(__file__).resolve().parent
MATCH_M = 15.0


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


def run_route(k: int, route: Path, counts: list[int], tmp: Path) -> list[dict[str, Any]]:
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
        started = time.perf_counter()
        _, signs = fuse(obs, catalogue, cfg)
        wall_s = time.perf_counter() - started
        rows.append({"route": k, "rides": n, "fuse_s": wall_s, **score(signs, truth)})
        print(f"route {k}, {n} rides: {len(signs)} signs, {wall_s:.1f} s", file=sys.stderr)
    return rows


def summary(rows: list[dict[str, Any]], counts: list[int]) -> list[dict[str, Any]]:
    table = pd.DataFrame(rows)
    one_s = float(table.loc[table["rides"] == 1, "fuse_s"].sum())
    out = []
    for n in counts:
        part = table.loc[table["rides"] == n]
        errors = np.concatenate([np.asarray(e, dtype=float) for e in part["errors_m"]])
        held = np.concatenate([np.asarray(h, dtype=bool) for h in part["held"]])
        true_signs = int(part["true_signs"].sum())
        out.append(
            {
                "rides": n,
                "true_signs": true_signs,
                "found": int(part["found"].sum()),
                "extra": int(part["extra"].sum()),
                "extra_rate": round(float(part["extra"].sum()) / max(true_signs, 1), 4),
                "unmatched": int(part["unmatched"].sum()),
                "median_error_m": round(float(np.median(errors)), 3) if len(errors) else None,
                "held": round(float(held.mean()), 3) if len(held) else None,
                "fuse_s": round(float(part["fuse_s"].sum()), 2),
                "time_per_ride_vs_one": round(float(part["fuse_s"].sum()) / n / one_s, 2),
            }
        )
    return out


def markdown(r: dict[str, Any]) -> str:
    lines = [
        "# A season of rides of one route fused (season.py)",
        "",
        f"`{r['command']}` at git {r['git_revision']}: {r['routes']} routes × {r['frames']} frames (synthetic"
        " + the real SimRa rides with Mapillary sign positions), true boxes, each ride re-noised with the"
        " simulator-like GPS error; default LocalizeConfig. *extra*: fused signs beyond the first of a true"
        " sign (a sign split in two or more); *time per ride*: fusion's wall time / rides, as a ratio to one"
        f" ride's in the same run ({r['one_ride_s']} s for one ride of every route).",
        "",
        "| rides | true signs | found | extra (rate) | fused signs of no true sign | median error [m] "
        "| inside `accuracy_m` | fusion time [s] | time per ride vs one ride |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in r["rows"]:
        lines.append(
            f"| {row['rides']} | {row['true_signs']} | {row['found']} | {row['extra']} "
            f"({row['extra_rate']:.1%}) | {row['unmatched']} | {row['median_error_m']} | {row['held']:.0%} | "
            f"{row['fuse_s']} | {row['time_per_ride_vs_one']}× |"
        )
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=3, help="synthetic routes (plus each real ride)")
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--rides", default="1,2,4,8,16,32", help="numbers of rides fused, comma-separated")
    parser.add_argument("--out", type=Path, default=HERE)
    parser.add_argument("--name", default="season", help="file names of the outputs")
    args = parser.parse_args()
    counts = sorted({int(x) for x in args.rides.split(",")} | {1})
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
            rows += run_route(k, route, counts, tmp)
    table = summary(rows, counts)
    result = {
        "command": "python benchmarks/localization/season.py " + " ".join(sys.argv[1:]),
        "git_revision": git_revision(),
        "routes": len({row["route"] for row in rows}),
        "frames": args.frames,
        "one_ride_s": round(sum(x["fuse_s"] for x in rows if x["rides"] == 1), 2),
        "rows": table,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / f"{args.name}.md").write_text(markdown(result))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
