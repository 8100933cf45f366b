"""Does the shipped default detector find the signs of the sample tours? Recall and precision per class.

The sample tours are simulated (``geosigns simulate``), painted with the project's own sign drawings; their
``truth_detections.csv`` holds the true box of every visible sign face. A detection is correct when its
class matches and IoU > 0.5 (each true box matched once, best score first).

    python benchmarks/default_model/sample_tour.py [TOUR_DIR ...] [--model M]

Without tour folders it scores every folder in sample_tours/. Writes sample_tour.json and sample_tour.md
next to this script.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from geosigns.config import DetectConfig
from geosigns.detect import boxes as bx
from geosigns.detect import detect_images, load_model
from geosigns.evaluate import detection as ev
from geosigns.provenance import git_revision

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SIZE_BINS_PX = (0.0, 16.0, 24.0, 40.0, np.inf)


def as_boxes(frame: pd.DataFrame) -> bx.Boxes:
    return bx.Boxes(
        frame[["x1", "y1", "x2", "y2"]].to_numpy(np.float64),
        frame["score"].to_numpy(np.float64),
        frame["class"].to_numpy(object),
    )


def match(truth: pd.DataFrame, found: pd.DataFrame, files: Sequence[str]) -> pd.DataFrame:
    """truth rows with a ``hit`` column, and the number of false detections per class (attrs)."""
    hits = np.zeros(len(truth), dtype=bool)
    false_by_class: dict[str, int] = {}
    for file in files:
        t = truth[truth["file"] == file]
        d = found[found["file"] == file]
        for code in sorted(set(t["class"]) | set(d["class"])):
            tc, dc = t[t["class"] == code], d[d["class"] == code].sort_values("score", ascending=False)
            used = np.zeros(len(tc), dtype=bool)
            if len(dc) and len(tc):
                overlaps = bx.iou_matrix(as_boxes(dc).xyxy, as_boxes(tc).xyxy)
            for k in range(len(dc)):
                if len(tc):
                    best = int(np.argmax(overlaps[k]))
                    if overlaps[k, best] > ev.MATCH_IOU and not used[best]:
                        used[best] = True
                        continue
                false_by_class[code] = false_by_class.get(code, 0) + 1
            hits[truth.index.get_indexer(tc.index[used])] = True
    out = truth.assign(hit=hits)
    out.attrs["false_by_class"] = false_by_class
    return out


def score_tour(
    tour: Path, model_path: Path | None, cfg: DetectConfig, sign_frames_only: bool, max_frames: int | None
) -> dict[str, Any]:
    truth = pd.read_csv(tour / "truth_detections.csv").reset_index(drop=True)
    files = sorted(p.name for p in (tour / "images").glob("*.jpg"))
    if sign_frames_only:
        files = [f for f in files if f in set(truth["file"])]
    if max_frames is not None and len(files) > max_frames:
        files = [files[i] for i in np.linspace(0, len(files) - 1, max_frames).round().astype(int)]
        truth = truth[truth["file"].isin(files)].reset_index(drop=True)
    started = time.time()
    found = detect_images(load_model(model_path), [tour / "images" / f for f in files], cfg)
    seconds = time.time() - started
    found["file"] = [Path(f).name for f in found["file"]]
    matched = match(truth, found, files)
    false_by_class = matched.attrs["false_by_class"]
    width = matched["x2"] - matched["x1"]
    per_class = {}
    for code, group in matched.groupby("class"):
        n_false = false_by_class.get(str(code), 0)
        per_class[str(code)] = {
            "n_truth": len(group),
            "recall": round(float(group["hit"].mean()), 3),
            "false_positives": n_false,
        }
    for code, n_false in false_by_class.items():
        per_class.setdefault(code, {"n_truth": 0, "recall": None, "false_positives": n_false})
    by_size = {}
    for lo, hi in itertools.pairwise(SIZE_BINS_PX):
        sel = (width >= lo) & (width < hi)
        if sel.any():
            by_size[f"{lo:.0f}-{hi:.0f} px"] = {
                "n": int(sel.sum()),
                "recall": round(float(matched["hit"][sel].mean()), 3),
            }
    tp = int(matched["hit"].sum())
    n_found = len(found)
    return {
        "tour": str(tour.relative_to(REPO)) if tour.is_relative_to(REPO) else str(tour),
        "frames": len(files),
        "frames_scored": ("frames with a true box" if sign_frames_only else "all frames")
        + (f", {len(files)} evenly spaced" if max_frames is not None else ""),
        "true_boxes": len(truth),
        "detections": n_found,
        "recall": round(tp / len(truth), 3) if len(truth) else None,
        "precision": round(tp / n_found, 3) if n_found else None,
        "per_class": per_class,
        "recall_by_width": by_size,
        "seconds_per_frame": round(seconds / max(len(files), 1), 2),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("tours", nargs="*", type=Path)
    parser.add_argument("--model", type=Path, default=None, help="detector model (default: the shipped one)")
    parser.add_argument(
        "--sign-frames-only", action="store_true", help="score only frames that show a sign (saves CPU time)"
    )
    parser.add_argument("--max-frames", type=int, default=None, help="score this many evenly spaced frames")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    torch.set_num_threads(args.threads)
    tours = args.tours or sorted(
        p for p in (REPO / "sample_tours").glob("*") if (p / "truth_detections.csv").exists()
    )
    if not tours:
        print("skip: no tour with truth_detections.csv given or in sample_tours/")
        return 0
    command = " ".join(
        ["python", "benchmarks/default_model/sample_tour.py", *(argv if argv is not None else sys.argv[1:])]
    )
    results = [
        score_tour(t.resolve(), args.model, DetectConfig(), args.sign_frames_only, args.max_frames)
        for t in tours
    ]
    report = {
        "command": command,
        "git_revision": git_revision(),
        "model": str(args.model or "shipped default"),
        "tours": results,
    }
    (HERE / "sample_tour.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    revision = report["git_revision"]
    lines = [f"# Default detector on the sample tours\n\nCommand: `{command}` at git {revision}\n"]
    for r in results:
        lines += [
            f"## {r['tour']}\n",
            f"{r['frames']} frames ({r['frames_scored']}), {r['true_boxes']} true boxes: "
            f"recall {r['recall']}, "
            f"precision {r['precision']} ({r['detections']} detections, "
            f"{r['seconds_per_frame']} s per frame).\n",
            "| class | true boxes | recall | false positives |",
            "|---|---|---|---|",
            *(
                f"| {c} | {v['n_truth']} | {v['recall']} | {v['false_positives']} |"
                for c, v in sorted(r["per_class"].items())
            ),
            "",
            "Recall by sign width: "
            + ", ".join(f"{k}: {v['recall']} (n={v['n']})" for k, v in r["recall_by_width"].items()),
            "",
        ]
    (HERE / "sample_tour.md").write_text("\n".join(lines), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
