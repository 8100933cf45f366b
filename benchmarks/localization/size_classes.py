"""Signs that are not the catalogue's size: what fitting the size class (``fit.fit_sign``) buys.

Real signs come in VwV-StVO size classes (a round sign 420, 600 or 750 mm); the catalogue holds class 2.
Simulated routes (synthetic and along the real SimRa rides in ../shared/data/rides/simra with the
Mapillary layout of ../shared/data/mapillary, read-only shared data; without it synthetic routes only;
no images, true boxes, the simulator's GPS) are made four times over the same world: every sign of the
catalogue's size, every sign of class 1 (0.7×), every sign of class 3 (1.25×), and classes 1–3 at 1:3:1
(``SimulationConfig.sign_sizes``). Each is localized with the default LocalizeConfig and with
``other_size_share = 0`` (the size taken as the catalogue's); per true main sign the nearest fused sign
of its class within 15 m gives the error and whether ``accuracy_m`` holds it; and with the size-class
prior left at ``other_size_share`` (``min_size_class_signs = 0``: no shares measured over the tour).

    python benchmarks/localization/size_classes.py [--seeds 4] [--frames 600] [--out benchmarks/localization]

Writes size_classes.md and size_classes.json (about 3 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import pandas as pd
from accuracy import SIZE_CLASSES, routes, score_tour, simulate_routes

from geosigns.config import LocalizeConfig
from geosigns.provenance import git_revision

HERE = Path(__file__).resolve().parent
WORLDS = {
    "catalogue size (class 2)": (1.0,),
    "classes 1-3 at 1:3:1": SIZE_CLASSES,
    "every sign class 1 (420 mm)": (0.7,),
    "every sign class 3 (750 mm)": (1.25,),
}


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=4, help="synthetic routes (plus each real ride)")
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--out", type=Path, default=HERE)
    args = parser.parse_args()
    fitted = LocalizeConfig()
    settings = {
        "size class fitted (default)": fitted,
        "fitted, the prior only (no tour shares)": dataclasses.replace(fitted, min_size_class_signs=0),
        "catalogue size assumed": dataclasses.replace(fitted, other_size_share=0.0),
    }
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for w, (world, sizes) in enumerate(WORLDS.items()):
            tours = simulate_routes(Path(tmp) / f"world{w}", args.seeds, args.frames, sizes)
            for name, cfg in settings.items():
                per_sign = pd.concat([score_tour([t], cfg)[0] for t in tours], ignore_index=True)
                rows.append(
                    {
                        "world": world,
                        "fit": name,
                        "signs": len(per_sign),
                        "median_error_m": round(float(per_sign["error_m"].median()), 2),
                        "p90_error_m": round(float(per_sign["error_m"].quantile(0.9)), 2),
                        "median_accuracy_m": round(float(per_sign["accuracy_m"].median()), 2),
                        "held": round(float((per_sign["error_m"] <= per_sign["accuracy_m"]).mean()), 3),
                    }
                )
                print(f"{world}, {name}: {rows[-1]}", file=sys.stderr)
    result = {
        "command": "python benchmarks/localization/size_classes.py " + " ".join(sys.argv[1:]),
        "git_revision": git_revision(),
        "routes": len(routes(args.seeds, args.frames)),
        "frames_per_route": args.frames,
        "other_size_share": fitted.other_size_share,
        "rows": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "size_classes.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / "size_classes.md").write_text(markdown(result))
    print(markdown(result))
    return 0


def markdown(r: dict[str, Any]) -> str:
    lines = [
        "# Signs that are not the catalogue's size",
        "",
        f"`{r['command']}` at git {r['git_revision']}: {r['routes']} routes × {r['frames_per_route']} frames"
        " (synthetic + the real SimRa rides with Mapillary sign positions), true boxes, the simulator's GPS"
        " (3 m RMS, τ 30 s, outliers); each world is the same routes and posts with the signs scaled."
        f" Default fit: the size class fitted (`other_size_share` {r['other_size_share']});"
        " the prior only: the shares not measured over each tour (`min_size_class_signs = 0`);"
        " the size taken as the catalogue's (`other_size_share = 0`).",
        "",
        "| world | fit | signs | median error [m] | p90 error [m] | median accuracy_m [m] "
        "| inside accuracy_m |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in r["rows"]:
        lines.append(
            f"| {row['world']} | {row['fit']} | {row['signs']} | {row['median_error_m']} | "
            f"{row['p90_error_m']} | {row['median_accuracy_m']} | {row['held']:.0%} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
