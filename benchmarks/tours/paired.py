"""Two runs of the tours benchmark on the same tours, compared sign by sign.

The pooled median error / pooled median floor of ``run.py`` moves when the set of matched signs moves
(one sign more or fewer shifts both medians). This pairs the signs both runs matched — same true sign,
a fused sign of its main class within 15 m in each — and reports the ratio of their errors.
It reads two folders of processed tours (``run.py --keep``: ``NAME/`` with ``ground_truth.geojson``
and ``NAME-out/signs.geojson``), nothing from ../shared.

    python benchmarks/tours/paired.py OLD_DIR NEW_DIR --out benchmarks/tours/paired.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import geopandas as gpd
import numpy as np

MATCH_M = 15.0


def sign_errors(tour: Path, out: Path) -> dict[str, float]:
    """Each true main sign's distance to the nearest fused sign of its main class, if within MATCH_M."""
    truth = gpd.read_file(tour / "ground_truth.geojson")
    signs_path = out / "signs.geojson"
    if truth.empty or not signs_path.exists():  # a stretch without signs: its file has no columns
        return {}
    truth = truth[truth["kind"] == "main"]
    if truth.empty:
        return {}
    signs = gpd.read_file(signs_path)
    if signs.empty:
        return {}
    crs = truth.estimate_utm_crs()
    truth, signs = truth.to_crs(crs), signs.to_crs(crs)
    main = signs["traffic_sign"].str.split(",").str[0]
    errors = {}
    for _, row in truth.iterrows():
        same = signs[main == str(row["traffic_sign"]).split(",")[0]]
        if len(same):
            d = float(same.distance(row.geometry).min())
            if d < MATCH_M:
                errors[str(row["sign_id"])] = d
    return errors


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("old", type=Path)
    parser.add_argument("new", type=Path)
    parser.add_argument("--out", type=Path, required=True, help="markdown file (a .json beside it)")
    args = parser.parse_args()
    ratios: list[float] = []
    per_tour = {}
    for tour in sorted(p for p in args.old.iterdir() if p.is_dir() and not p.name.endswith("-out")):
        if not (args.new / tour.name).is_dir():
            continue
        old = sign_errors(tour, args.old / f"{tour.name}-out")
        new = sign_errors(args.new / tour.name, args.new / f"{tour.name}-out")
        common = sorted(set(old) & set(new))
        per_tour[tour.name] = {"old": len(old), "new": len(new), "both": len(common)}
        ratios += [new[k] / old[k] for k in common if old[k] > 0]
    if not ratios:
        print("no sign matched in both runs: nothing to compare", file=sys.stderr)
        return 1
    r = np.array(ratios)
    result = {
        "command": "python benchmarks/tours/paired.py " + " ".join(sys.argv[1:]),
        "signs_in_both": len(r),
        "median_new_over_old": round(float(np.median(r)), 3),
        "geometric_mean_new_over_old": round(float(np.exp(np.log(r).mean())), 3),
        "share_worse": round(float((r > 1).mean()), 3),
        "tours": per_tour,
    }
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# Two tours-benchmark runs, sign by sign (`benchmarks/tours/paired.py`)",
        "",
        f"`{result['command']}`: the {len(r)} true signs both runs matched (a fused sign of the main "
        f"class within {MATCH_M:g} m); error of the new run / the old, per sign: median "
        f"**{result['median_new_over_old']}**, geometric mean {result['geometric_mean_new_over_old']}; "
        f"{100 * result['share_worse']:.0f} % of the signs worse.",
        "",
        "| tour | matched (old) | matched (new) | in both |",
        "|---|---|---|---|",
        *(f"| {k} | {v['old']} | {v['new']} | {v['both']} |" for k, v in per_tour.items()),
    ]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
