"""Accuracy of both feature networks on the GTSRB test split, their confusions, and the full-image cost.

Model 1 (``geosigns/data/models/features-gtsrb43.safetensors``, all 43 classes, the shipped default) and
model 2 (``benchmarks/features/features-gtsrb33.safetensors``, without the ten GTSDB-10 classes, for the
few-shot detector benchmark) are evaluated on the test images of the classes they were trained on, exactly
as ``geosigns evaluate features --gtsrb DIR --model FILE --format json`` does. The speed figure is the time
of ``FeatureNet.features`` over a 1360×800 image at the detector's 8 scales (factor 1.3) on this CPU.
Writes ``results.json`` and ``results.md`` next to this script.

    python benchmarks/features/evaluate_features.py [--gtsrb DIR] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from geosigns.detect.features import load_feature_net, output_size
from geosigns.train.feature_net import evaluate_feature_net
from geosigns.train.gtsrb import CLASS_NAMES

HERE = Path(__file__).resolve().parent
REPO = Path(__file__).resolve().parents[2]
GTSRB = REPO / ".." / "shared" / "data" / "gtsrb"
MODELS = {
    "features-gtsrb43": REPO / "geosigns" / "data" / "models" / "features-gtsrb43.safetensors",
    "features-gtsrb33": HERE / "features-gtsrb33.safetensors",
}
IMAGE_HW_PX = (800, 1360)
N_SCALES = 8
SCALE_STEP = 1.3


def full_image_seconds(model: Path, threads: int, repeats: int = 3) -> dict[str, Any]:
    """Median wall time of relu3 maps over one GTSDB-sized image at all detector scales."""
    torch.set_num_threads(threads)
    net, _ = load_feature_net(model)
    image = torch.rand(1, 3, *IMAGE_HW_PX)
    sizes = [
        (round(IMAGE_HW_PX[0] / SCALE_STEP**k), round(IMAGE_HW_PX[1] / SCALE_STEP**k))
        for k in range(N_SCALES)
    ]
    times = []
    with torch.no_grad():
        for _ in range(repeats):
            start = time.perf_counter()
            for size in sizes:
                net.features(F.interpolate(image, size=size, mode="bilinear", align_corners=False))
            times.append(time.perf_counter() - start)
    windows = sum(output_size(h) * output_size(w) for h, w in sizes)
    return {
        "seconds_median": round(float(np.median(times)), 3),
        "threads": threads,
        "windows": windows,
        "load_average_1min": round(os.getloadavg()[0], 2),  # the 2-core machine is shared
    }


def markdown(results: dict[str, Any]) -> str:
    lines = [
        "# Feature network CNN^F on GTSRB",
        "",
        "Written by `benchmarks/features/evaluate_features.py`.",
        "",
    ]
    lines += [
        "| model | classes | test images | accuracy | trained with | epochs | train time |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in results["models"].items():
        meta = r["metadata"]
        lines.append(
            f"| `{name}` | {len(r['per_class'])} | {r['n']} | {100 * r['accuracy']:.2f} % | "
            f"`{meta.get('command', '?')}` | {meta.get('epochs', '?')} | {meta.get('train_time_s', '?')} s |"
        )
    lines += ["", "Paper (§VI-B): 97.0 % on the 12,630 test images; humans 98.8 %.", ""]
    for name, r in results["models"].items():
        lines += [f"## Most confused pairs: `{name}`", "", "| true | predicted | count |", "|---|---|---|"]
        for pair in r["confused_pairs"]:
            lines.append(
                f"| {pair['true']} {CLASS_NAMES[pair['true']]} | {pair['predicted']} "
                f"{CLASS_NAMES[pair['predicted']]} | {pair['count']} |"
            )
        worst = sorted(r["per_class"].items(), key=lambda kv: kv[1]["accuracy"])[:5]
        lines += [
            "",
            "Lowest per-class accuracy: "
            + ", ".join(
                f"{c} {CLASS_NAMES[int(c)]} {100 * v['accuracy']:.1f} % (n={v['n']})" for c, v in worst
            ),
            "",
        ]
    speed = results["speed"]
    lines += [
        "## Full-image cost",
        "",
        f"`FeatureNet.features` over a {IMAGE_HW_PX[1]}×{IMAGE_HW_PX[0]} image at {N_SCALES} scales "
        f"(factor {SCALE_STEP}): {speed['seconds_median']} s median with {speed['threads']} CPU thread(s), "
        f"{speed['windows']} windows of 32×32 px; 1-minute load average {speed['load_average_1min']} "
        "on this shared 2-core machine when measured.",
        "",
    ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--gtsrb", type=Path, default=GTSRB, help="GTSRB root (default: ../shared/data/gtsrb)"
    )
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    if not (args.gtsrb / "Test.csv").is_file() and not (args.gtsrb / "Final_Test").is_dir():
        print(f"skipped: GTSRB not found at {args.gtsrb.resolve()}", file=sys.stderr)
        return 0
    results: dict[str, Any] = {"gtsrb": str(args.gtsrb), "models": {}}
    for name, path in MODELS.items():
        if not path.is_file():
            print(f"skipped {name}: {path} does not exist (train it first)", file=sys.stderr)
            continue
        net, info = load_feature_net(path)
        evaluation = evaluate_feature_net(net, info, args.gtsrb, n_threads=args.threads)
        results["models"][name] = {**evaluation.to_dict(), "metadata": info.metadata}
        print(f"{name}: accuracy {evaluation.accuracy:.4f} on {evaluation.n} test images")
    if not results["models"]:
        return 0
    results["speed"] = full_image_seconds(next(p for p in MODELS.values() if p.is_file()), args.threads)
    (HERE / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (HERE / "results.md").write_text(markdown(results))
    print(f"wrote {HERE / 'results.json'} and {HERE / 'results.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
