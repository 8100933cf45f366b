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
    scored = score_sets(model, {"real_gtsdb_267": (images, dm.GTSDB_DETECT)})["real_gtsdb_267"]
    result = {"git": git_revision(), "images": len(images), **scored}
    (HERE / "real_267.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    heights = scored["box_height"]
    lines = [
        "# The shipped model on the real GTSDB DE:267 frames",
        "",
        f"`python benchmarks/default_model/real_267.py` at git {result['git']}: {len(images)} GTSDB frames "
        "with a DE:267 (no entry) sign, GTSDB's own boxes as truth, the shipped model as `geosigns detect` "
        "runs it.",
        "",
        "| AP DE:267 | final boxes: precision (every class) | recall | false boxes per frame "
        "| box heights: boxes, bias, spread, rms (log, detected / true) |",
        "|---|---|---|---|---|",
        f"| {scored['map']:.3f} | {scored['precision_all_classes']} | {scored['recall']} "
        f"| {scored['false_boxes_per_image']} | {heights['boxes']}, {100 * heights['bias']:.1f} %, "
        f"{100 * heights['spread']:.1f} %, {100 * heights['rms']:.1f} % |",
        "",
    ]
    (HERE / "real_267.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
