"""Build the shipped default detector (the paper's cyclist signs) with the library recipe, and compare it.

The data (rendered examples, GTSDB negatives and frames, validation scenes, the gate's frames) come from
:mod:`geosigns.train.default_model`; training, hard-negative mining, the window gate, the per-class
thresholds t_c by best F1 on the validation scenes and the choice of head are
:func:`geosigns.train.recipe.train_recipe` — what ``geosigns train forest`` runs. This script only puts
the shared data in and scores the result, beside a baseline model (default: the shipped one), on the same
evaluation: rendered test scenes on GTSDB 500-599, the real GTSDB frames with a DE:267 sign, and the
sample tour (every frame). Both models run as ``geosigns detect`` does (gated where they have a gate).

Reads ../shared (beside the repository; skips with a message when it is missing) and writes datasets under
--work (outside the repository). Output: report.json and report.md next to this script and the model in
--work/model; with --ship, the model in geosigns/data/models as well.

    python benchmarks/default_model/build.py --train-frames 200 --eval-frames 30 --mine-frames 20
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from geosigns.catalogue import load_catalogue
from geosigns.config import DetectConfig
from geosigns.detect.features import load_feature_net
from geosigns.detect.forest import ForestConfig
from geosigns.detect.model import default_model_path, load_model, save_model
from geosigns.evaluate.detection import fmt
from geosigns.evaluate.labelled import LabelledImage, score_sets, score_table
from geosigns.provenance import finite, git_revision
from geosigns.train import default_model as dm
from geosigns.train import synth
from geosigns.train.detector import TrainConfig
from geosigns.train.examples import ExampleSet
from geosigns.train.gate import GateTrainConfig
from geosigns.train.recipe import RecipeConfig, RecipeData, train_recipe
from geosigns.train.thresholds import Thresholds

log = logging.getLogger("default_model")

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SHARED = dm.SharedData(REPO / ".." / "shared")
SHIP_DIR = REPO / "geosigns" / "data" / "models"
SAMPLE_TOUR = REPO / "sample_tours" / "synthetic-ride"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--examples", type=int, default=15, help="examples per class")
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "geosigns-default-model")
    parser.add_argument("--features", type=Path, default=None, help="feature network (default: the shipped)")
    parser.add_argument("--train-frames", type=int, default=None, help="limit the training frames used")
    parser.add_argument("--eval-frames", type=int, default=30, help="validation and test scenes each")
    parser.add_argument("--mine-frames", type=int, default=20, help="training-frame parts to mine on")
    parser.add_argument("--real-frames", type=int, default=None, help="limit the real GTSDB-267 frames")
    parser.add_argument("--tour-step", type=int, default=1, help="score every n-th sample-tour frame")
    parser.add_argument("--trees", type=int, default=100)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--colour-cells", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--gate", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--gate-scenes", type=int, default=160)
    parser.add_argument("--gate-sim-frames", type=int, default=40, help="per simulated tour")
    parser.add_argument("--gate-real", type=int, default=60, help="real GTSDB training frames with signs")
    parser.add_argument("--gate-epochs", type=int, default=8)
    parser.add_argument(
        "--baseline", type=Path, default=None, help="model to compare with (default: the shipped one)"
    )
    parser.add_argument("--ship", action="store_true", help="also write the model to geosigns/data/models")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    if (skip := SHARED.skip_line()) is not None:
        print(skip)
        return 0
    torch.set_num_threads(args.threads)
    started = time.time()
    command = " ".join(
        ["python", "benchmarks/default_model/build.py", *(argv if argv is not None else sys.argv[1:])]
    )
    work: Path = args.work
    work.mkdir(parents=True, exist_ok=True)
    catalogue = load_catalogue()
    feature_net, feature_info = load_feature_net(args.features)
    baseline = load_model(args.baseline or default_model_path())  # read before --ship replaces it

    train_bg = synth.gtsdb_backgrounds(SHARED.gtsdb, SHARED.split(dm.TRAIN_FRAMES, args.train_frames))
    val_bg = synth.gtsdb_backgrounds(SHARED.gtsdb, SHARED.split(dm.VAL_FRAMES, args.eval_frames))
    test_bg = synth.gtsdb_backgrounds(SHARED.gtsdb, SHARED.split(dm.TEST_FRAMES, args.eval_frames))
    examples, examples_record = dm.training_examples(args.examples, work, catalogue, train_bg, SHARED)
    real_others = dm.gtsdb_other_signs(train_bg, work)
    negatives = dm.background_patches(train_bg)
    validation = dm.eval_scenes(val_bg, catalogue, dm.VALIDATION_SEED, work / "val", SHARED)
    gate_frames: list[LabelledImage] = []
    gate_line = "no gate"
    if args.gate:
        gate_frames, gate_line = dm.gate_frames(
            catalogue, SHARED, work, args.gate_scenes, args.gate_sim_frames, args.gate_real
        )
    data_line = (
        f"../shared: {args.examples} examples per class rendered from data/signs/DE-png and "
        f"geosigns.simulate.drawings onto {len(train_bg)} GTSDB training frames (DE:267: half GTSRB "
        f"class-17 crops); {len(negatives)} background patches, {len(real_others)} real GTSDB other signs; "
        f"validation {len(validation)} rendered scenes on GTSDB "
        f"{dm.VAL_FRAMES.start}-{dm.VAL_FRAMES.stop - 1}; "
        f"mining {args.mine_frames} 680x400 parts of training frames; gate: {gate_line}"
    )
    data = RecipeData(
        examples=ExampleSet.concat([examples, real_others]),
        negatives=negatives,
        validation=validation,
        mining=dm.mining_frames(train_bg, args.mine_frames) if args.mine_frames else [],
        gate_frames=gate_frames,
        record={"summary": data_line, "training_examples": examples_record},
    )
    config = RecipeConfig(
        train=TrainConfig(
            forest=ForestConfig(n_trees=args.trees, class_weight="balanced_subsample", seed=dm.SEED),
            scales=dm.SCALES,
            colour_cells=args.colour_cells,
            seed=dm.SEED,
        ),
        combine="auto",
        mine_rounds=1,
        mine_per_round=1000,
        gate=GateTrainConfig(epochs=args.gate_epochs) if args.gate else None,
    )
    provenance = {"command": command, "data": data_line, "examples_per_class": args.examples}
    model = train_recipe(data, catalogue, feature_net, feature_info, config, provenance)
    build_s = round(time.time() - started)
    save_model(model, work / "model")
    log.info("built in %d s: head %s", build_s, model.combine)

    sets = {
        "test": (dm.eval_scenes(test_bg, catalogue, dm.TEST_SEED, work / "test", SHARED), DetectConfig()),
        "real_gtsdb_267": (dm.real_267_images(SHARED)[: args.real_frames], dm.GTSDB_DETECT),
        "sample_tour": (dm.tour_frames(SAMPLE_TOUR, args.tour_step), DetectConfig()),
    }
    results = {"new": score_sets(model, sets), "baseline": score_sets(baseline, sets)}
    recipe = model.provenance["recipe"]
    report = finite(
        {
            "command": command,
            "git_revision": git_revision(),
            "build_seconds": build_s,
            "seconds": round(time.time() - started),
            "data": data_line,
            "sets": {
                name: {"images": len(images), "boxes": int(sum(len(i.truth) for i in images))}
                for name, (images, _) in sets.items()
            },
            "new": {
                "combine": model.combine,
                "validation_map_per_head": recipe["combine_map"],
                "validation": model.provenance["metrics"]["validation"],
                "thresholds": recipe["thresholds"],
                "mining": recipe["mining"],
                "gate": recipe["gate"],
                "train_counts": model.provenance["train_counts"],
                "path": str(work / "model"),
            },
            "baseline": {
                "path": str(args.baseline or "shipped (geosigns/data/models)"),
                "command": baseline.provenance.get("command"),
                "gate_command": (baseline.provenance.get("gate") or {}).get("command"),
                "combine": baseline.combine,
                "git_revision": baseline.provenance.get("git_revision"),
            },
            "results": results,
        }
    )
    if args.ship:
        save_model(model, SHIP_DIR)
        report["shipped"] = str(SHIP_DIR.relative_to(REPO))
    (HERE / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    (HERE / "report.md").write_text(markdown(report), encoding="utf-8")
    log.info("done in %.0f s", time.time() - started)
    return 0


def markdown(report: dict[str, Any]) -> str:
    new, base = report["new"], report["baseline"]
    mining = new["mining"]
    lines = [
        "# Default detector: the recipe build against the baseline",
        "",
        f"Command: `{report['command']}` (revision {report['git_revision'][:10]}; "
        f"build {report['build_seconds']} s,",
        f"{report['seconds']} s with the evaluation, on the team's shared 2-core CPU).",
        "",
        f"Data: {report['data']}.",
        "",
        "Built by `geosigns.train.recipe.train_recipe` (what `geosigns train forest` runs): forest "
        "(class-balanced) and logistic head on relu3 + colour cells, one round of hard-negative mining, "
        "the window gate, t_c per class by best F1 on the validation scenes, the head with the best "
        "validation mAP.",
        "",
        "Validation mAP per head: "
        + ", ".join(f"{k} {fmt(v)}" for k, v in new["validation_map_per_head"].items())
        + f" → **{new['combine']}**. Mining: "
        + ", ".join(f"round {m['round']}: {m['added']} windows from {m['frames']} frames" for m in mining)
        + ".",
        "",
        f"Baseline: {base['path']} (head {base['combine']}; `{base['command']}`"
        + (f", gate `{base['gate_command']}`" if base.get("gate_command") else "")
        + ").",
        "",
        "Both models run as `geosigns detect` does (gated where they have a gate); mAP over every candidate "
        "down to t_min (IoU > 0.5); P / R at each model's own t_c; false boxes = boxes at or above t_c "
        "matching no true box of their class, any class.",
        "",
    ]
    lines += score_table(report["sets"], report["results"], ("baseline", "new"))
    lines += ["", "## New model: t_c per class (validation)", "", *Thresholds.table(new["thresholds"])]
    if report.get("shipped"):
        lines += ["", f"Shipped to `{report['shipped']}`."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
