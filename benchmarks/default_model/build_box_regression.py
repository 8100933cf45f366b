"""Fit a built detector's box regression (`geosigns.detect.refine`) on simulated tours, and compare it.

Box heights are distances: on the tours benchmark session 17's boxes, before any regression, were 2.7 % small
with a 5.5 % spread (`benchmarks/tours/box_heights-session17-model.md`), and the box rules cannot do
better than the pyramid's steps. This adds
R-CNN's bounding-box regression to the model (the network and its boxes' scores are unchanged):

* training frames: ``--tours`` simulated tours of ``--frames`` frames at 1280×720 (seeds from 701; none of
  the benchmarks' 100-107, 200, 404), every ``--step``-th frame with its exact true boxes; odd seeds in
  front of GTSDB *training* photos (0-399 without a catalogue sign), even ones before the drawn scenery;
* ``--per-box`` jittered windows per true box (as the pyramid sees a sign), ridge regression from relu3
  on a 48-px canvas to the offset back to the box; the penalty chosen on the last fifth of the frames
  (whole tours held out), then refitted on all.

Then both models run as ``geosigns detect`` does on: rendered test scenes on GTSDB 500-599, real GTSDB
frames with DE:267 (the paper's pyramid and the model's), and the sample tour — mAP at IoU > 0.5 and the
box height error against the truth of the boxes that match (log detected / true height: bias and spread).

Reads ../shared (beside the repository; skips with a message when it is missing); writes the model to
--work/model and, with --ship, to geosigns/data/models. Output: box_regression.json / .md next to this file.

    python benchmarks/default_model/build_box_regression.py --work /tmp/boxreg --ship
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from geosigns.catalogue import load_catalogue
from geosigns.config import DetectConfig
from geosigns.detect.model import default_model_path, load_model, save_model
from geosigns.evaluate.labelled import Sets, score_sets, score_table
from geosigns.provenance import finite, git_revision
from geosigns.simulate import SimulationConfig, simulate_tour
from geosigns.train import default_model as dm
from geosigns.train import synth
from geosigns.train.box_regression import add_box_regression

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SHARED = dm.SharedData(REPO / ".." / "shared")
SHIP_DIR = REPO / "geosigns" / "data" / "models"
SAMPLE_TOUR = REPO / "sample_tours" / "synthetic-ride"
FIRST_SEED = 701

log = logging.getLogger("build_box_regression")


def training_tours(work: Path, n_tours: int, n_frames: int) -> list[Path]:
    """The simulated training tours under ``work`` (made once; odd seeds before street photos)."""
    photos = dm.street_photos(SHARED, dm.TRAIN_FRAMES)
    tours = []
    for seed in range(FIRST_SEED, FIRST_SEED + n_tours):
        tour = work / f"sim-{seed}"
        if not (tour / "truth_detections.csv").exists():
            cfg = SimulationConfig(
                seed=seed,
                n_frames=n_frames,
                image_width_px=1280,
                image_height_px=720,
                backdrops=photos if seed % 2 else (),
            )
            simulate_tour(tour, cfg, force=True)
        tours.append(tour)
    return tours


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--work", type=Path, required=True, help="folder for the training tours and the model"
    )
    parser.add_argument("--model", type=Path, help="the detector to add the regression to (default: shipped)")
    parser.add_argument("--tours", type=int, default=30)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--step", type=int, default=2)
    parser.add_argument("--per-box", type=int, default=12)
    parser.add_argument("--test-scenes", type=int, default=50)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--ship", action="store_true", help="also write the model to geosigns/data/models")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    if (skip := SHARED.skip_line()) is not None:
        print(skip)
        return 0
    torch.set_num_threads(args.threads)
    started = time.time()
    command = " ".join(
        ["python", "benchmarks/default_model/build_box_regression.py", *(argv or sys.argv[1:])]
    )
    revision = git_revision()
    args.work.mkdir(parents=True, exist_ok=True)
    baseline = load_model(args.model or default_model_path()).with_net(box_regressor=None)
    tours = training_tours(args.work, args.tours, args.frames)
    frames = [f for tour in tours for f in dm.tour_frames(tour, args.step)]
    data = (
        f"{len(tours)} simulated tours (seeds {FIRST_SEED}-{FIRST_SEED + len(tours) - 1}, "
        f"{args.frames} frames at 1280x720, one frame in {args.step}; odd seeds before GTSDB 0-399 photos "
        "without a catalogue sign, even ones before the drawn scenery)"
    )
    model = add_box_regression(
        baseline, frames, args.per_box, dm.SEED, {"command": command, "git_revision": revision, "data": data}
    )
    record = model.provenance["box_regression"]
    save_model(model, args.work / "model")
    fit_s = round(time.time() - started)

    catalogue = load_catalogue()
    test_bg = synth.gtsdb_backgrounds(SHARED.gtsdb, SHARED.split(dm.TEST_FRAMES, args.test_scenes))
    sets: Sets = {
        "test": (
            dm.eval_scenes(test_bg, catalogue, dm.TEST_SEED, args.work / "test", SHARED),
            DetectConfig(),
        ),
        "real_gtsdb_267": (dm.real_267_images(SHARED), dm.GTSDB_DETECT),
        "real_gtsdb_267_model_pyramid": (dm.real_267_images(SHARED), DetectConfig()),
        "sample_tour": (dm.tour_frames(SAMPLE_TOUR), DetectConfig()),
    }
    results = {"new": score_sets(model, sets), "baseline": score_sets(baseline, sets)}
    report = finite(
        {
            "command": command,
            "git_revision": revision,
            "fit_seconds": fit_s,
            "seconds": round(time.time() - started),
            "data": data,
            "regression": record,
            "baseline": str(args.model or "shipped (geosigns/data/models)"),
            "sets": {
                name: {"images": len(images), "boxes": int(sum(len(i.truth) for i in images))}
                for name, (images, _) in sets.items()
            },
            "results": results,
        }
    )
    if args.ship:
        save_model(model, SHIP_DIR)
        report["shipped"] = str(SHIP_DIR.relative_to(REPO))
    (HERE / "box_regression.json").write_text(
        json.dumps(report, indent=2, sort_keys=True) + "\n", encoding="utf-8"
    )
    (HERE / "box_regression.md").write_text(markdown(report), encoding="utf-8")
    log.info("done in %.0f s", time.time() - started)
    return 0


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f} %"


def _signed(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:+.1f} %"


def markdown(report: dict[str, Any]) -> str:
    reg = report["regression"]
    before, after = reg["held_out_sd_before"], reg["held_out_sd_after"]
    lines = [
        "# Box regression: the final boxes moved onto their signs (`geosigns.detect.refine`)",
        "",
        f"Command: `{report['command']}` (revision {report['git_revision'][:10]}; "
        f"fit {report['fit_seconds']} s, "
        f"{report['seconds']} s with the evaluation, on the team's shared 2-core CPU).",
        "",
        f"Training: {report['data']}; {reg['examples']} jittered windows ({reg['per_box']} per true box), "
        f"ridge penalty {reg['alpha']:g} chosen on the last {reg['held_out_frames']} frames. Held out, the "
        f"windows' size offset spreads {100 * before[0]:.1f} % before and **{100 * after[0]:.1f} %** after "
        f"the regression; centre x {100 * before[1]:.1f} → {100 * after[1]:.1f} %, y {100 * before[2]:.1f} → "
        f"{100 * after[2]:.1f} % of the window. Baseline: {report['baseline']} (the same network and boxes "
        "without the regression).",
        "",
        "Both models run as `geosigns detect` does (gated); mAP over every candidate down to t_min "
        "(IoU > 0.5), "
        "P / R at t_c. Box heights: log(detected / true height) of the boxes at t_c that match a true box of "
        "their class (IoU > 0.5): mean (bias), standard deviation (spread), root mean square.",
        "",
    ]
    lines += score_table(report["sets"], report["results"], ("baseline", "new"))
    lines += [
        "",
        "| set | model | boxes | bias | spread | rms |",
        "|---|---|---|---|---|---|",
    ]
    for name in report["sets"]:
        for which in ("baseline", "new"):
            h = report["results"][which][name]["box_height"]
            lines.append(
                f"| {name} | {which} | {h['boxes']} | {_signed(h.get('bias'))} | {_pct(h.get('spread'))} | "
                f"{_pct(h.get('rms'))} |"
            )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
