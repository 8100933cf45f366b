"""Train the shipped detector's window gate and measure what it changes against the exact path.

The gate (geosigns/detect/gate.py) is trained on frames with known sign boxes: rendered scenes on GTSDB
training frames (0-399, as build.py's training frames) and frames of simulated tours (the project's own
scenery, seeds other than the sample tours'). Its threshold passes --recall of the held-out positive
windows. Then, on data it never saw, the shipped model is run exactly (every window) and gated:

* the default-model test: the 30 rendered scenes on GTSDB 500-599 of build.py (same seed), plus 90 more;
* the real GTSDB frames showing a DE:267 (GTSRB 17) sign;
* the sample tour (simulated, 1280×720).

For each: mAP over every candidate down to t_min, precision / recall at the model's t_c, the fraction of
windows the gate passes, and seconds per frame. Exact and gated share one CNN pass per frame: the gated
maps are the exact ones with rejected windows set to background (the tiled inference computes the same
values to float rounding; tests/detect/test_gate.py checks that).

Reads ../shared (GTSDB frames, sign drawings) and writes gate.json / gate.md beside this script; with
--ship, writes the model with its gate to geosigns/data/models.

    python benchmarks/default_model/gate.py --ship
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import build
import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F

from geosigns.config import DetectConfig
from geosigns.detect import boxes as bx
from geosigns.detect import load_model, save_model
from geosigns.detect.detector import model_scales
from geosigns.detect.fcn import ScaleMap, probability_maps, resize_image
from geosigns.detect.features import preprocess
from geosigns.detect.gate import WindowGate
from geosigns.detect.model import DetectorModel
from geosigns.images import read_image
from geosigns.provenance import git_revision
from geosigns.simulate.tour import SimulationConfig, simulate_tour
from geosigns.train import synth
from geosigns.train.gate import GateTrainConfig, gate_samples, train_gate

log = logging.getLogger("gate")
HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
TRAIN_SEED = 321
SIM_SEEDS = (101, 102, 103)
"""Simulated training tours (the sample tour in sample_tours/ is seed 9)."""


def simulated_frames(work: Path, n_frames: int) -> list[build.EvalImage]:
    out = []
    for seed in SIM_SEEDS:
        tour = work / f"sim-{seed}"
        if not (tour / "truth_detections.csv").exists():
            simulate_tour(tour, SimulationConfig(seed=seed, n_frames=n_frames), force=True)
        out += tour_images(tour, 1)
    return out


def real_frames(numbers: Sequence[int]) -> list[build.EvalImage]:
    """Real GTSDB frames with every annotated sign (any class) as a positive: the gate must learn real
    signs too, not only rendered ones (trained on rendered ones alone it lost 16 % of the real DE:267)."""
    gt = synth.read_gtsdb_boxes(build.GTSDB / "gt.txt")
    out = []
    for n in numbers:
        found = gt.get(n, [])
        boxes = bx.Boxes(
            np.array([b for b, _ in found], dtype=np.float64).reshape(-1, 4),
            np.ones(len(found)),
            np.array(["sign"] * len(found), dtype=object),
        )
        out.append(build.EvalImage(f"gtsdb/{n:05d}", read_image(build.GTSDB / f"{n:05d}.jpg"), boxes))
    return out


def tour_images(tour: Path, step: int) -> list[build.EvalImage]:
    truth = pd.read_csv(tour / "truth_detections.csv", dtype={"file": str, "class": str})
    images = []
    for name in sorted(p.name for p in (tour / "images").glob("*.jpg"))[::step]:
        rows = truth[truth["file"] == name]
        boxes = bx.Boxes(
            rows[["x1", "y1", "x2", "y2"]].to_numpy(np.float64),
            np.ones(len(rows)),
            rows["class"].to_numpy(object),
        )
        images.append(build.EvalImage(f"{tour.name}/{name}", read_image(tour / "images" / name), boxes))
    return images


def compare(
    model: DetectorModel, gate: WindowGate, images: Sequence[build.EvalImage], codes: list[str]
) -> dict:
    """Exact vs gated on the same CNN pass per image: mAP, P/R at t_c, windows passed, seconds."""
    cfg = DetectConfig()
    scales = model_scales(model, cfg)
    parts = {s.code: s.parts for s in model.catalogue.signs}
    exact, gated, passed = [], [], []
    gated_model = model.with_net(gate=gate)
    seconds = {"exact": 0.0, "gated": 0.0}
    for image in images:
        started = time.perf_counter()
        maps = probability_maps(model.net, image.rgb, scales)
        seconds["exact"] += time.perf_counter() - started
        with torch.no_grad():
            best = [
                F.max_pool2d(gate.net(preprocess(resize_image(image.rgb, s)[None])), 3, 1, 1)[0, 0].numpy()
                for s in scales
            ]
        masked = [
            ScaleMap(np.where(b[None] >= gate.threshold, m.values, 0.0), m.scale_x, m.scale_y)
            for m, b in zip(maps, best, strict=True)
        ]
        passed.append(float(np.mean([(b >= gate.threshold).mean() for b in best])))
        for out, probs in ((exact, maps), (gated, masked)):
            out.append(
                bx.select_boxes(
                    bx.candidates(probs, model.sign_columns, cfg.t_min),
                    parts,
                    model.class_nms_iou,
                    cfg.nms_iou,
                )
            )
        started = time.perf_counter()
        probability_maps(gated_model.net, image.rgb, scales)  # the real tiled path, for its time
        seconds["gated"] += time.perf_counter() - started
    result = {
        "exact": build.score(exact, images, codes, model.thresholds),
        "gated": build.score(gated, images, codes, model.thresholds),
        "windows_passed": round(float(np.mean(passed)), 4),
        "seconds_per_image": {k: round(v / len(images), 2) for k, v in seconds.items()},
        "image_px": list(images[0].rgb.shape[:2]),
    }
    result["map_difference"] = round(result["gated"]["map"] - result["exact"]["map"], 4)
    for part in ("exact", "gated"):
        result[part].pop("per_class")
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "geosigns-gate")
    parser.add_argument("--train-scenes", type=int, default=160)
    parser.add_argument("--sim-frames", type=int, default=40, help="frames per simulated training tour")
    parser.add_argument("--real-frames", type=int, default=60, help="real GTSDB training frames with signs")
    parser.add_argument("--recall", type=float, default=GateTrainConfig.recall)
    parser.add_argument("--epochs", type=int, default=GateTrainConfig.epochs)
    parser.add_argument("--extra-test-scenes", type=int, default=90)
    parser.add_argument("--ship", action="store_true", help="write the model with its gate to the package")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    if not (build.GTSDB / "gt.txt").exists() or not build.SIGNS_PNG.exists():
        print("skip: ../shared/data/gtsdb or data/signs/DE-png not found; see ../shared/README.md")
        return 0
    torch.set_num_threads(2)
    started = time.time()
    command = " ".join(
        ["python", "benchmarks/default_model/gate.py", *(argv if argv is not None else sys.argv[1:])]
    )
    model = replace(load_model(None), gate=None)
    codes = model.catalogue.codes
    scales = model_scales(model, DetectConfig())
    with_267 = {
        n
        for n, found in synth.read_gtsdb_boxes(build.GTSDB / "gt.txt").items()
        if any(c == 17 for _, c in found)
    }

    train_numbers = [n for n in build.TRAIN_FRAMES if n not in with_267][: args.train_scenes]
    scenes = build.eval_scenes(
        synth.gtsdb_backgrounds(build.GTSDB, train_numbers),
        model.catalogue,
        build.SYNTH,
        TRAIN_SEED,
        args.work / "train",
    )
    gt = synth.read_gtsdb_boxes(build.GTSDB / "gt.txt")
    with_signs = [n for n in train_numbers[::-1] if gt.get(n)][
        : args.real_frames
    ]  # other frames than the scenes'
    frames = [*scenes, *simulated_frames(args.work, args.sim_frames), *real_frames(with_signs)]
    rng = np.random.default_rng(TRAIN_SEED)
    order = rng.permutation(len(frames))
    n_held = len(frames) // 5
    held = [frames[i] for i in order[:n_held]]
    train = [frames[i] for i in order[n_held:]]
    samples = {
        name: [s for im in part for s in gate_samples(im.rgb, im.truth.xyxy, scales)]
        for name, part in (("train", train), ("held", held))
    }
    config = GateTrainConfig(recall=args.recall, epochs=args.epochs)
    gate = train_gate(samples["train"], samples["held"], config)
    gate = WindowGate(
        gate.net,
        gate.threshold,
        {
            **gate.metadata,
            "command": command,
            "git_revision": git_revision(),
            "data": f"{len(scenes)} rendered scenes on GTSDB training frames (../shared) + "
            f"{len(SIM_SEEDS) * args.sim_frames} frames of simulated tours (seeds {list(SIM_SEEDS)}) + "
            f"{len(with_signs)} real GTSDB training frames with all their signs; 1/5 held out",
        },
    )
    log.info("gate threshold %.3f: %s", gate.threshold, gate.metadata)

    test_numbers = [n for n in build.TEST_FRAMES if n not in with_267]
    test = build.eval_scenes(
        synth.gtsdb_backgrounds(build.GTSDB, test_numbers[:30]),
        model.catalogue,
        build.SYNTH,
        build.SEED + 2,
        args.work / "test",
    )
    more = build.eval_scenes(
        synth.gtsdb_backgrounds(build.GTSDB, test_numbers[: args.extra_test_scenes]),
        model.catalogue,
        build.SYNTH,
        build.SEED + 3,
        args.work / "test-more",
    )
    report: dict[str, Any] = {
        "command": command,
        "git_revision": git_revision(),
        "gate": {"threshold": gate.threshold, **gate.metadata},
        "default_model_test": compare(model, gate, test, codes),
        "more_test_scenes": compare(model, gate, more, codes),
        "real_gtsdb_267": compare(model, gate, build.real_267_images(), ["DE:267"]),
        "sample_tour": compare(model, gate, tour_images(REPO / "sample_tours" / "synthetic-ride", 1), codes),
        "wall_s": round(time.time() - started),
    }
    (HERE / "gate.json").write_text(json.dumps(build.finite(report), indent=2) + "\n")
    (HERE / "gate.md").write_text(markdown(report))
    print(markdown(report))
    if args.ship:
        shipped = load_model(None)
        save_model(
            replace(shipped, gate=gate, provenance={**shipped.provenance, "gate": gate.metadata}),
            build.SHIP_DIR,
        )
    return 0


def markdown(r: dict[str, Any]) -> str:
    g = r["gate"]
    lines = [
        "# The shipped detector's window gate: exact vs gated",
        "",
        f"`{r['command']}` at {r['git_revision']} ({r['wall_s']} s). Gate threshold {g['threshold']:.3f}: on "
        f"held-out frames it passes {g['held_out_recall']:.3f} of the positive windows and "
        f"{g['held_out_pass_fraction']:.4f} of all windows. Data: {g['data']}.",
        "",
        "mAP over every candidate down to t_min; P / R at the model's thresholds t_c; seconds per image on "
        "this machine (exact = every window; gated = the tiled path).",
        "",
        "| set | images | px | exact mAP | gated mAP | Δ | exact P / R | gated P / R | windows passed "
        "| s exact | s gated |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in ("default_model_test", "more_test_scenes", "real_gtsdb_267", "sample_tour"):
        c = r[name]
        e, q = c["exact"], c["gated"]
        lines.append(
            f"| {name} | {e['n_images']} | {c['image_px'][1]}×{c['image_px'][0]} | {e['map']:.4f} | "
            f"{q['map']:.4f} | "
            f"{c['map_difference']:+.4f} | {e['precision']:.3f} / {e['recall']:.3f} | "
            f"{q['precision']:.3f} / {q['recall']:.3f} | {c['windows_passed']:.3f} | "
            f"{c['seconds_per_image']['exact']} | {c['seconds_per_image']['gated']} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
