"""Two runs of the tours benchmark on the same tours, compared sign by sign.

The pooled median error / pooled median floor of ``run.py`` moves when the set of matched signs moves
(one sign more or fewer shifts both medians). This pairs the signs both runs matched — the same visible
true sign matched in each, as ``run.py`` matches (its :func:`run.sign_errors_m`) — and reports the
ratio of their errors.
It reads two folders of processed tours (``run.py --keep``: ``NAME/`` with ``ground_truth.geojson``
and ``NAME-out/signs.geojson``), nothing from ../shared.

    python benchmarks/tours/paired.py OLD_DIR NEW_DIR --out benchmarks/tours/paired.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from run import MATCH_M, sign_errors_m  # run.py beside this script: the benchmark's own matching


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("old", type=Path)
    parser.add_argument("new", type=Path)
    parser.add_argument("--out", type=Path, required=True, help="markdown file (a .json beside it)")
    args = parser.parse_args()
    ratios: list[float] = []
    per_tour = {}
    for tour in sorted(p for p in args.old.iterdir() if p.is_dir() and not p.name.endswith("-out")):
        processed = [d / f"{tour.name}-out" / "signs.geojson" for d in (args.old, args.new)]
        if not all(p.is_file() for p in processed):
            print(f"note: {tour.name} is not processed in both folders: left out", file=sys.stderr)
            continue
        old = sign_errors_m(tour, args.old / f"{tour.name}-out")
        new = sign_errors_m(args.new / tour.name, args.new / f"{tour.name}-out")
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
