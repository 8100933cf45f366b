"""The shipped model on the real GTSDB DE:267 frames, as ``geosigns detect`` prints its boxes: AP, the
precision of its final boxes over every class, and their heights against GTSDB's hand-drawn boxes.

``build_finetuned.py`` / ``build_box_regression.py`` score this set while they build a model; this script
scores the shipped one alone, with the metrics of ``geosigns.evaluate`` as they are now (session 28:
a duplicate box on one sign no longer counts as a second height, false boxes of classes without truth
count against precision).

Reads ../shared (GTSDB frames; read-only shared data) and exits with a ``skip:`` line when it is
missing. About a minute on 2 cores.

    python benchmarks/default_model/real_267.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

from geosigns.config import DetectConfig
from geosigns.detect.model import load_model
from geosigns.evaluate.labelled import score_sets
from geosigns.provenance import git_revision
from geosigns.train import default_model as dm

HERE = Path(__file__).resolve().parent
SHARED = HERE.parents[1] / ".." / "shared"


def main() -> int:
    if not (SHARED / "data" / "gtsdb").is_dir():
        print(f"skip: {SHARED / 'data' / 'gtsdb'} is missing (the shared GTSDB frames)")
        return 0
    torch.set_num_threads(2)
    images = dm.real_267_images(dm.SharedData(SHARED))
    model = load_model(None)
    sets = {
        "the model's own pyramid (as `geosigns detect` runs it)": (images, DetectConfig()),
        "the paper's pyramid from scale 1 (the build reports' real_gtsdb_267)": (images, dm.GTSDB_DETECT),
    }
    scored = score_sets(model, sets)
    result = {"git": git_revision(), "images": len(images), "sets": scored}
    (HERE / "real_267.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    lines = [
        "# The shipped model on the real GTSDB DE:267 frames",
        "",
        f"`python benchmarks/default_model/real_267.py` at git {result['git']}: {len(images)} GTSDB frames "
        "with a DE:267 (no entry) sign, GTSDB's own boxes as truth, the shipped model with its t_c and box "
        "regression.",
        "",
        "| pyramid | AP DE:267 | final boxes: precision (every class) | recall | false boxes per frame "
        "| box heights: boxes, bias, spread, rms (log, detected / true) |",
        "|---|---|---|---|---|---|",
    ]
    for name, row in scored.items():
        h = row["box_height"]
        lines.append(
            f"| {name} | {row['map']:.3f} | {row['precision_all_classes']} | {row['recall']} "
            f"| {row['false_boxes_per_image']} | {h['boxes']}, {100 * h['bias']:.1f} %, "
            f"{100 * h['spread']:.1f} %, {100 * h['rms']:.1f} % |"
        )
    lines.append("")
    (HERE / "real_267.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
