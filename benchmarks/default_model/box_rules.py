"""Box rules of a model on every evaluation source, and what its false boxes are.

The network runs once per image (candidates down to t_min, before any NMS); then for each rule — global
NMS overlap, parts suppression, parts bonus — the boxes are re-selected and scored: mAP with t_c tuned on
that same set (an upper bound per rule, for comparing rules, not a test figure). Sources: the validation
scenes and tour the shipped rules were chosen on, and the test scenes and sample tour they were not.
Then the false boxes at the model's own rules and t_c are sorted: on another class's sign (IoU > 0.5), on
a sign but misplaced (0.1 < IoU <= 0.5; "pictogram" when the box is a part class inside its sign), or on
background.

Reads ../shared (skips with a message when missing) and the datasets build_finetuned.py wrote under
--work. Output: box_rules.json / box_rules.md next to this script.

    python benchmarks/default_model/box_rules.py --work /tmp/ft5
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geosigns.config import DetectConfig
from geosigns.detect import boxes as bx
from geosigns.detect.detector import select as detector_select
from geosigns.detect.model import DetectorModel, default_model_path, load_model
from geosigns.evaluate.labelled import LabelledImage, detect_candidates, read_labelled_csv
from geosigns.provenance import git_revision
from geosigns.train import default_model as dm
from geosigns.train.thresholds import NMS_CHOICES, tune_on_detections

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SHARED = dm.SharedData(REPO / ".." / "shared")


def sources(work: Path, codes: Sequence[str]) -> dict[str, list[LabelledImage]]:
    return {
        "validation scenes": read_labelled_csv(work / "val" / "boxes.csv", codes),
        "validation tour (sim-404)": dm.tour_frames(work / "sim-404"),
        "test scenes": read_labelled_csv(work / "test" / "boxes.csv", codes),
        "sample tour": dm.tour_frames(REPO / "sample_tours" / "synthetic-ride"),
    }


def select(model: DetectorModel, c: bx.Boxes, overlap: float, suppress: bool, bonus: bool) -> bx.Boxes:
    """The boxes under one rule, fitted as the model fits its boxes (voting, aspects, scales)."""
    rules = model.with_net(part_suppression=suppress, part_bonus=bonus)
    return detector_select(rules, DetectConfig(nms_iou=overlap), c, apply_thresholds=False)


def false_box_kinds(
    found: Sequence[bx.Boxes],
    truths: Sequence[bx.Boxes],
    thresholds: dict[str, float],
    parts: dict[str, tuple[str, ...]],
) -> dict[str, int]:
    kinds = {
        "other class on a sign": 0,
        "pictogram of its sign": 0,
        "misplaced on a sign": 0,
        "background": 0,
    }
    for boxes, truth in zip(found, truths, strict=True):
        for box, label, score in zip(boxes.xyxy, boxes.labels, boxes.scores, strict=True):
            if score < thresholds.get(str(label), np.inf):
                continue
            iou = bx.iou_matrix(box[None], truth.xyxy)[0] if len(truth) else np.zeros(0)
            if len(iou) and ((iou > 0.5) & (truth.labels == label)).any():
                continue
            if len(iou) and (iou > 0.5).any():
                kinds["other class on a sign"] += 1
            elif len(iou) and (iou > 0.1).any():
                j = int(iou.argmax())
                inside = bx.inside_fraction(box[None], truth.xyxy[j][None])[0, 0] > bx.PART_INSIDE
                pictogram = inside and str(label) in parts.get(str(truth.labels[j]), ())
                kinds["pictogram of its sign" if pictogram else "misplaced on a sign"] += 1
            else:
                kinds["background"] += 1
    return kinds


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, required=True, help="the --work folder of build_finetuned.py")
    parser.add_argument("--model", type=Path, default=None, help="default: the shipped model")
    args = parser.parse_args(argv)
    if SHARED.missing() or not (args.work / "val" / "boxes.csv").is_file():
        print("skip: ../shared or the build's datasets under --work are missing (run build_finetuned.py)")
        return 0
    torch.set_num_threads(2)
    model = load_model(args.model or default_model_path())
    codes = list(model.catalogue.codes)
    parts = {s.code: tuple(s.parts) for s in model.catalogue.signs}
    sets = sources(args.work, codes)
    cands = {name: detect_candidates(model, images, DetectConfig()) for name, images in sets.items()}
    rules: list[dict[str, Any]] = []
    for bonus, suppress, overlap in itertools.product((True, False), (False, True), NMS_CHOICES):
        row: dict[str, Any] = {"nms_iou": overlap, "part_suppression": suppress, "part_bonus": bonus}
        for name, images in sets.items():
            truths = [im.truth for im in images]
            present = sorted({str(c) for t in truths for c in t.labels})
            found = [select(model, c, overlap, suppress, bonus) for c in cands[name]]
            row[name] = round(tune_on_detections(found, truths, present).mean_ap, 4)
        rules.append(row)
    own = {
        name: false_box_kinds(
            [select(model, c, model.nms_iou, model.part_suppression, model.part_bonus) for c in cands[name]],
            [im.truth for im in sets[name]],
            model.thresholds,
            parts,
        )
        for name in sets
    }
    report = {
        "command": "python benchmarks/default_model/box_rules.py "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "git_revision": git_revision(),
        "model": {
            "nms_iou": model.nms_iou,
            "part_suppression": model.part_suppression,
            "part_bonus": model.part_bonus,
        },
        "sets": {
            name: {"images": len(v), "boxes": int(sum(len(i.truth) for i in v))} for name, v in sets.items()
        },
        "rules": rules,
        "false_boxes_at_the_models_rules": own,
    }
    (HERE / "box_rules.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    names = list(sets)
    lines = [
        "# Box rules on every source (benchmarks/default_model/box_rules.py)",
        "",
        f"`{report['command']}` at {report['git_revision'][:10]}; the shipped model's rules: global NMS "
        f"{model.nms_iou}, parts suppression {model.part_suppression}, parts bonus {model.part_bonus} "
        "(chosen on the two "
        "validation sources by their mean mAP). mAP with t_c tuned on each set itself (compares rules; "
        "not a test figure).",
        "",
        "| NMS | suppression | bonus | " + " | ".join(names) + " |",
        "|---" * (3 + len(names)) + "|",
    ]
    for r in rules:
        lines.append(
            f"| {r['nms_iou']} | {r['part_suppression']} | {r['part_bonus']} | "
            + " | ".join(f"{r[n]:.3f}" for n in names)
            + " |"
        )
    lines += [
        "",
        "False boxes at the model's rules and t_c:",
        "",
        "| set | " + " | ".join(own[names[0]]) + " |",
    ]
    lines.append("|---" * (1 + len(own[names[0]])) + "|")
    for name in names:
        lines.append(f"| {name} | " + " | ".join(str(v) for v in own[name].values()) + " |")
    (HERE / "box_rules.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
