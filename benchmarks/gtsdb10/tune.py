"""Choose the GTSDB-10 training recipe on the validation images only (the test images stay unseen).

Each recipe (mining images, rounds and windows per image, trees, head regularisation) trains forest+ and
head+ as ``run.py`` does, derives mean+ and geomean+, and scores all four on the 100 validation images from
cached feature maps. Reads ``../shared`` (GTSRB, GTSDB) and ``benchmarks/features/features-gtsrb33``;
writes tune.json / tune.md beside this file after every recipe.

    python benchmarks/gtsdb10/tune.py [--cache DIR] [--jobs 2] [--only N,...]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections import Counter
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import run  # noqa: E402  (the benchmark's data, training and scoring)

SESSION3 = replace(run.Recipe(), colour=False)  # every pool image mined, local maxima only
BASE = replace(SESSION3, n_mine=40, local_max=False)  # session 2's recipe
RECIPES = (
    BASE,
    SESSION3,
    replace(SESSION3, mine_rounds=3),
    replace(SESSION3, n_trees=150),
    replace(SESSION3, head_c=0.1),
    run.Recipe(),  # session 4 = session 3 + colour-layout features
)
VARIANT_NAMES = ("forest+", "head+", "mean+", "geomean+")
MIN_BOXES = 5
"""Classes with fewer validation boxes (11: 2, 14: 1, 18: 3) make the plain validation mAP jump by up to 0.1
on one box; recipes are compared on the mean AP of the classes with at least this many boxes."""


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    run.add_options(parser)
    parser.add_argument("--only", default=None, help="comma-separated indices into RECIPES")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    skip = run.missing_data(args.features)
    if skip:
        print(skip)
        return 0
    torch.set_num_threads(2)
    from geosigns.detect.model import save_model

    wanted = [v for v in run.VARIANTS if v.name in VARIANT_NAMES]
    chosen = [int(i) for i in args.only.split(",")] if args.only else range(len(RECIPES))
    out_json = HERE / "tune.json"
    for index in chosen:
        recipe = RECIPES[index]
        started = time.time()
        setup = run.prepare(args.features, args.cache, recipe, args.jobs, ["val", "pool"])
        models = run.train_variants(setup, recipe, wanted, args.cache)
        staging = args.cache / "tune-models"
        for name, model in models.items():
            save_model(model, staging / name)
        boxes = run.score_images(setup.split["val"], staging, wanted, args.jobs, started, None, args.cache)
        truth = [run.truth_boxes(setup.gt, n) for n in setup.split["val"]]
        scores = run.tune_thresholds(models, wanted, boxes, truth)
        counts = Counter(str(c) for t in truth for c in t.labels)
        stable = [c for c, k in counts.items() if k >= MIN_BOXES]
        row = {
            "recipe": asdict(recipe),
            "val_mAP": {k: round(v["val_mAP"], 4) for k, v in scores.items()},
            "val_mAP_stable": {
                k: round(sum(v["val_AP"][c] for c in stable) / len(stable), 4) for k, v in scores.items()
            },
            "stable_classes": sorted(stable, key=int),
            "val_AP": {k: {c: round(a, 3) for c, a in v["val_AP"].items()} for k, v in scores.items()},
            "features": setup.provenance["feature_net"],
            "git_revision": setup.provenance["git_revision"],
            "runtime_s": round(time.time() - started),
        }
        logging.info("recipe %d %s: %s", index, asdict(recipe), row["val_mAP"])
        rows: list[dict[str, Any]] = json.loads(out_json.read_text())["runs"] if out_json.exists() else []
        rows = [r for r in rows if not (r["recipe"] == row["recipe"] and r["features"] == row["features"])]
        rows.append(row)
        out_json.write_text(json.dumps({"runs": rows}, indent=2) + "\n")
        write_markdown(rows, HERE / "tune.md")
    return 0


def write_markdown(rows: list[dict[str, Any]], path: Path) -> None:
    keys = list(asdict(BASE))
    lines = [
        "# GTSDB-10 recipe tuning on the 100 validation images (tune.py)",
        "",
        "Validation only; test images are not scored here. Each cell: mAP over the ten classes / mean AP",
        f"over the classes with at least {MIN_BOXES} validation boxes (the recipe is chosen on the second).",
        "",
        "| " + " | ".join(keys) + " | " + " | ".join(VARIANT_NAMES) + " | features | time (s) |",
        "|" + "---|" * (len(keys) + len(VARIANT_NAMES) + 2),
    ]
    for r in rows:
        values = " | ".join(str(r["recipe"][k]) for k in keys)
        stable = r.get("val_mAP_stable", {})
        nan = float("nan")
        maps = " | ".join(f"{r['val_mAP'].get(n, nan):.3f} / {stable.get(n, nan):.3f}" for n in VARIANT_NAMES)
        lines.append(f"| {values} | {maps} | {Path(r['features']).name} | {r['runtime_s']} |")
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
