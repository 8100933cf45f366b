"""How far the detector's box heights are from the true ones on kept tours (localization turns box
height into distance, so a bias or spread here is a distance error).

Reads a folder of processed tours (``run.py --keep``: ``NAME/truth_detections.csv`` and
``NAME-out/detections.csv``), nothing from ../shared. Each detection is paired with the true box of its
frame it overlaps most (IoU ≥ 0.3, same class); reported: log(detected / true height) — mean (bias),
standard deviation (spread), median — over all, by true height and by class.

    python benchmarks/tours/box_heights.py /tmp/tours28 --out benchmarks/tours/box_heights.md
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from geosigns.detect.boxes import iou_matrix

MIN_IOU = 0.3
HEIGHT_BINS_PX = (0, 20, 30, 45, 70, 10_000)
XYXY = ["x1", "y1", "x2", "y2"]


def paired_heights(work: Path) -> pd.DataFrame:
    """One row per detection matched to a true box: class, true height [px], log height and width ratios."""
    rows = []
    for out in sorted(work.glob("*-out")):
        tour = work / out.name[: -len("-out")]
        truth = pd.read_csv(tour / "truth_detections.csv")
        found = pd.read_csv(out / "detections.csv")
        for file, boxes in found.groupby("file"):
            true = truth[truth["file"] == file]
            if true.empty:
                continue
            iou = iou_matrix(boxes[XYXY].to_numpy(float), true[XYXY].to_numpy(float))
            for k, (_, box) in enumerate(boxes.iterrows()):
                j = int(iou[k].argmax())
                match = true.iloc[j]
                if iou[k, j] < MIN_IOU or match["class"] != box["class"]:
                    continue
                height_px = float(match["y2"] - match["y1"])
                width_px = float(match["x2"] - match["x1"])
                rows.append(
                    {
                        "tour": tour.name,
                        "class": box["class"],
                        "true_height_px": height_px,
                        "log_ratio": float(np.log((box["y2"] - box["y1"]) / height_px)),
                        "log_width_ratio": float(np.log((box["x2"] - box["x1"]) / width_px)),
                    }
                )
    return pd.DataFrame(rows, columns=["tour", "class", "true_height_px", "log_ratio", "log_width_ratio"])


def table(groups: pd.core.groupby.SeriesGroupBy, title: str) -> list[str]:
    stats = groups.agg(["count", "mean", "std", "median"])
    lines = [f"| {title} | boxes | bias (mean) | spread (sd) | median |", "|---|---|---|---|---|"]
    for key, r in stats.iterrows():
        lines.append(
            f"| {key} | {int(r['count'])} | {100 * r['mean']:+.1f} % | {100 * r['std']:.1f} % | "
            f"{100 * r['median']:+.1f} % |"
        )
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("work", type=Path, help="folder of processed tours (run.py --keep)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    df = paired_heights(args.work)
    if df.empty:
        print(f"no detection in {args.work} matched a true box: nothing to report", file=sys.stderr)
        return 1
    df["size"] = pd.cut(df["true_height_px"], HEIGHT_BINS_PX).astype(str)
    lr = df["log_ratio"]
    lines = [
        "# Box heights against the truth on kept tours (`benchmarks/tours/box_heights.py`)",
        "",
        f"`python benchmarks/tours/box_heights.py {' '.join(sys.argv[1:])}`: {len(df)} detections paired "
        f"with a true box of their class (IoU ≥ {MIN_IOU}); log(detected / true height) as a percentage: "
        f"bias **{100 * lr.mean():+.1f} %**, spread **{100 * lr.std():.1f} %**, median "
        f"{100 * lr.median():+.1f} %.",
        "",
        *table(df.groupby("size")["log_ratio"], "true height [px]"),
        "",
        *table(df.groupby("class")["log_ratio"], "class"),
        "",
        "Widths, log(detected / true width), by class (a sign turned away from the camera looks narrower, "
        "not lower; localization reads the less shrunk side):",
        "",
        *table(df.groupby("class")["log_width_ratio"], "class"),
    ]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
