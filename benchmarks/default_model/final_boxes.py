"""The shipped model's final boxes (those at or above t_c, what ``geosigns detect`` prints) against every
candidate down to t_min, and what other t_c rules would give.

``build_finetuned.py`` reports mAP over every candidate; a user of ``geosigns detect`` gets the boxes at
or above each class's t_c, whose AP is the ranked curve cut at t_c's recall. This script rebuilds
``build_finetuned.py``'s validation frames (40 rendered scenes on GTSDB 400-499, 240 frames of a
simulated tour, 96 sign-free full-HD frames) and its test sets (50 scenes rendered on GTSDB 500-599,
the full-HD test frames without a catalogue sign), runs the shipped model once over them as
``geosigns detect`` does, and scores t_c rules chosen on validation only: best F-beta per class shrunk
toward the pooled cut, with and without the false-box budget (``geosigns.train.thresholds``).

Reads ../shared (GTSDB frames, sign drawings; read-only shared data) and exits with a ``skip:`` line
when it is missing. About 6 minutes on 2 cores.

    python benchmarks/default_model/final_boxes.py [--work /tmp/geosigns-final-boxes]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from build_finetuned import FULL_HD, SHARED, VALIDATION_TOUR_SEEDS, catalogue_free_sets

from geosigns.catalogue import load_catalogue
from geosigns.config import DetectConfig
from geosigns.detect.boxes import Boxes
from geosigns.detect.detector import refine, select
from geosigns.detect.model import DetectorModel, load_model
from geosigns.evaluate.detection import (
    all_false_positives,
    average_precision,
    final_average_precision,
    rank_class,
)
from geosigns.evaluate.labelled import LabelledImage, detect_candidates
from geosigns.provenance import git_revision
from geosigns.train import default_model as dm
from geosigns.train import synth
from geosigns.train.thresholds import (
    FALSE_BOX_BUDGET,
    SHRINK_BOXES,
    cap_false_boxes,
    sign_free_indices,
    tune_on_detections,
)

HERE = Path(__file__).resolve().parent


def boxes_of(model: DetectorModel, images: Sequence[LabelledImage], cfg: DetectConfig) -> list[Boxes]:
    """Every box down to t_min under the model's box rules, moved by its box regression: what
    ``geosigns detect`` prints once t_c cuts them (the regression moves boxes, never their scores)."""
    return [
        refine(model, image.rgb(), select(model, cfg, c, False))
        for image, c in zip(images, detect_candidates(model, images, cfg), strict=True)
    ]


def scores(
    boxes: Sequence[Boxes], truths: Sequence[Boxes], codes: Sequence[str], t_c: Mapping[str, float]
) -> dict[str, float]:
    ranked, final, tp, fp, n_truth = [], [], 0, 0, 0
    for code in codes:
        r = rank_class(boxes, truths, code)
        if r.n_truth == 0:
            continue
        ranked.append(average_precision(r))
        final.append(final_average_precision(r, t_c[code]))
        above = r.scores >= t_c[code]
        tp += int(r.true_positive[above].sum())
        fp += int((~r.true_positive[above]).sum())
        n_truth += r.n_truth
    return {
        "map_ranked": round(float(np.mean(ranked)), 4),
        "map_final": round(float(np.mean(final)), 4),
        "precision": round(tp / max(tp + fp, 1), 4),
        "recall": round(tp / max(n_truth, 1), 4),
    }


def false_per_frame(boxes: Sequence[Boxes], t_c: Mapping[str, float]) -> float:
    return round(all_false_positives(boxes, [Boxes.empty() for _ in boxes], t_c) / max(len(boxes), 1), 4)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "geosigns-final-boxes")
    args = parser.parse_args()
    if (skip := SHARED.skip_line()) is not None:
        print(skip)
        return 0
    torch.set_num_threads(2)
    model, catalogue, cfg = load_model(None), load_catalogue(), DetectConfig()
    codes = list(model.sign_columns.values())
    val_bg = synth.gtsdb_backgrounds(SHARED.gtsdb, SHARED.split(dm.VAL_FRAMES, 40))
    validation = dm.eval_scenes(val_bg, catalogue, dm.VALIDATION_SEED, args.work / "val", SHARED)
    validation += dm.simulated_frames(args.work, 240, VALIDATION_TOUR_SEEDS)
    validation += dm.sign_free_frames(SHARED, dm.VAL_FRAMES, FULL_HD, other_signs=True)[:96]
    test_bg = synth.gtsdb_backgrounds(SHARED.gtsdb, SHARED.split(dm.TEST_FRAMES, 50))
    test = dm.eval_scenes(test_bg, catalogue, dm.TEST_SEED, args.work / "test", SHARED)
    more_bg = synth.gtsdb_backgrounds(SHARED.gtsdb, SHARED.split(dm.TEST_FRAMES)[:90])
    more = dm.eval_scenes(more_bg, catalogue, dm.TEST_SEED + 1, args.work / "more", SHARED)  # gate.py's
    free_sets = {name: boxes_of(model, ims, c) for name, (ims, c) in catalogue_free_sets(96).items()}
    val_boxes, test_boxes = boxes_of(model, validation, cfg), boxes_of(model, test, cfg)
    val_truth, test_truth = [im.truth for im in validation], [im.truth for im in test]
    more_boxes, more_truth = boxes_of(model, more, cfg), [im.truth for im in more]
    val_free = sign_free_indices(validation)

    rules: dict[str, dict[str, float]] = {"shipped t_c": dict(model.thresholds)}
    for beta, budget in ((1.0, True), (2.0, True), (3.0, True), (2.0, False)):
        t = tune_on_detections(val_boxes, val_truth, codes, 0.5, SHRINK_BOXES, beta)
        if budget:
            t = cap_false_boxes(t, val_boxes, val_truth, FALSE_BOX_BUDGET, val_free)
        rules[f"best F{beta:g}, shrunk{' + false-box budget' if budget else ''}"] = dict(t.values)
    rows = {
        name: {
            **scores(test_boxes, test_truth, codes, t),
            "more_scenes": scores(more_boxes, more_truth, codes, t),
            **{f"false_per_frame_{k}": false_per_frame(b, t) for k, b in free_sets.items()},
            "false_per_frame_val_sign_free": false_per_frame([val_boxes[i] for i in val_free], t),
        }
        for name, t in rules.items()
    }
    result: dict[str, Any] = {
        "command": "python benchmarks/default_model/final_boxes.py " + " ".join(sys.argv[1:]),
        "git_revision": git_revision(),
        "validation_frames": len(validation),
        "test_scenes": len(test),
        "test_boxes": int(sum(len(t) for t in test_truth)),
        "more_scenes": len(more),
        "more_boxes": int(sum(len(t) for t in more_truth)),
        "free_frames": {k: len(v) for k, v in free_sets.items()},
        "rules": rows,
        "t_c": {name: {c: round(v, 4) for c, v in t.items()} for name, t in rules.items()},
    }
    (HERE / "final_boxes.json").write_text(json.dumps(result, indent=2) + "\n")
    (HERE / "final_boxes.md").write_text(markdown(result))
    print(markdown(result))
    return 0


def markdown(r: dict[str, Any]) -> str:
    lines = [
        "# The shipped model's final boxes (final_boxes.py)",
        "",
        f"`{r['command']}` at git {r['git_revision']}: t_c rules chosen on build_finetuned.py's "
        f"{r['validation_frames']} validation frames, scored on its {r['test_scenes']} test scenes "
        f"({r['test_boxes']} boxes; rendered on GTSDB 500-599) and the full-HD test frames without a "
        f"catalogue sign ({r['free_frames']}). *final mAP*: AP of the boxes at or above t_c (what "
        "`geosigns detect` prints); *ranked*: every candidate down to t_min. The false-box budget "
        f"({FALSE_BOX_BUDGET} per frame) counts validation's sign-free frames.",
        "",
        f"*more scenes*: {r['more_scenes']} other scenes on those frames ({r['more_boxes']} boxes; the seed"
        " after the test's, as `gate.py`'s), added after the rules were picked and used to pick none.",
        "",
        "| rule | final mAP | ranked mAP | precision at t_c | recall at t_c | more scenes: final / ranked "
        "mAP | false boxes per sign-free frame | per frame with only other signs | per sign-free "
        "validation frame |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in r["rules"].items():
        more = row["more_scenes"]
        lines.append(
            f"| {name} | {row['map_final']:.3f} | {row['map_ranked']:.3f} | {row['precision']:.3f} | "
            f"{row['recall']:.3f} | {more['map_final']:.3f} / {more['map_ranked']:.3f} | "
            f"{row['false_per_frame_sign_free_full_hd']:.3f} | "
            f"{row['false_per_frame_other_signs_full_hd']:.3f} | {row['false_per_frame_val_sign_free']:.3f} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
