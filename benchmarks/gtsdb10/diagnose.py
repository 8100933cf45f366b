"""Where the GTSDB-10 detectors lose AP: recall at the candidate cut vs background ranked above true signs.

Reads the boxes that ``run.py`` scored (``--cache``, default /tmp/gtsdb10-cache/boxes-<n>.json, written by
every run) and the split in ``results.json``; writes diagnose.json and diagnose.md beside this file.

    python benchmarks/gtsdb10/diagnose.py
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from geosigns.evaluate.detection import boxes_from_json, truth_boxes
from geosigns.train.synth import gtsdb_boxes, read_gtsdb_boxes

HERE = Path(__file__).resolve().parent
GTSDB = HERE.parents[1] / ".." / "shared" / "data" / "gtsdb"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cache", type=Path, default=Path("/tmp/gtsdb10-cache"))
    args = parser.parse_args()
    results = json.loads((HERE / "results.json").read_text())
    val, test = results["split"]["validation_images"], results["split"]["test_images"]
    boxes_file = args.cache / f"boxes-{len(test)}.json"
    if not (GTSDB / "gt.txt").exists() or not boxes_file.exists():
        print(f"skip: needs ../shared and {boxes_file} (run benchmarks/gtsdb10/run.py first)")
        return 0
    from geosigns.detect.boxes import iou_matrix
    from geosigns.evaluate.detection import rank_class

    targets = [str(c) for c in sorted(int(c) for c in next(iter(results["variants"].values()))["test_AP"])]
    gt = read_gtsdb_boxes(GTSDB / "gt.txt")
    truth = []
    for n in test:
        xyxy, ids = gtsdb_boxes(gt, n, [int(c) for c in targets])
        truth.append(truth_boxes([(b, str(c)) for b, c in zip(xyxy.tolist(), ids, strict=True)]))
    scored = json.loads(boxes_file.read_text())
    out: dict[str, Any] = {"test_images": len(test), "boxes_file": str(boxes_file), "variants": {}}
    for name, per_image in scored.items():
        boxes = [boxes_from_json(b) for b in per_image][len(val) :]
        rows = {}
        for code in targets:
            best = []
            for found, true in zip(boxes, truth, strict=True):
                wanted = true.labels == code
                same = found.labels == code
                if not wanted.any():
                    continue
                if not same.any():
                    best += [0.0] * int(wanted.sum())
                    continue
                best += iou_matrix(true.xyxy[wanted], found.xyxy[same]).max(axis=1).tolist()
            ranked = rank_class(boxes, truth, code)
            tp = ranked.true_positive.astype(bool)
            tp_scores = ranked.scores[tp]
            median_tp = float(np.median(tp_scores)) if tp.any() else float("nan")
            rows[code] = {
                "n_truth": len(best),
                "recall_at_t_min": float(np.mean(np.array(best) > 0.5)) if best else float("nan"),
                "detections": len(ranked.scores),
                "true_score_p10_p50": [float(np.percentile(tp_scores, q)) for q in (10, 50)]
                if tp.any()
                else [],
                "false_above_0.5": int((ranked.scores[~tp] >= 0.5).sum()),
                "false_above_median_true": int((ranked.scores[~tp] >= median_tp).sum()),
            }
        out["variants"][name] = rows
    (HERE / "diagnose.json").write_text(json.dumps(out, indent=2) + "\n")
    lines = [
        "# GTSDB-10: recall at the candidate cut and background above true signs (diagnose.py)",
        "",
        f"{len(test)} test images; boxes from `{boxes_file.name}` of the committed run.",
        "",
        "| variant | class | boxes | recall (IoU > 0.5, score ≥ 0.2) | detections | true score p10 / p50 "
        "| false ≥ 0.5 | false ≥ median true |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, rows in out["variants"].items():
        for code, r in rows.items():
            p = " / ".join(f"{v:.2f}" for v in r["true_score_p10_p50"]) or "–"
            lines.append(
                f"| {name} | {code} | {r['n_truth']} | {r['recall_at_t_min']:.2f} | {r['detections']} | {p} "
                f"| {r['false_above_0.5']} | {r['false_above_median_true']} |"
            )
    (HERE / "diagnose.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
