"""Build the trained detector: CNN^F fine-tuned with a linear head on many rendered windows, and compare it.

The few-shot path (15 examples per class, forest on the GTSRB features: ``build.py``, ``geosigns train
forest``) stays the paper's experiment. This is the best model the project builds from what it has
(:mod:`geosigns.train.finetune`): the feature network and a head over the catalogue's classes learn
together from

* windows of ``--per-class`` rendered single-sign images per class on GTSDB training frames (both drawings,
  companions, distractor signs as ``other``), each sign seen as the pyramid sees it plus near misses;
* real GTSRB training crops: class 17 as DE:267, the other 42 classes as ``other``;
* windows of whole GTSDB training frames: their real signs as ``other`` and plain background;
* a quarter of every batch GTSRB crops through CNN^F's own 43-class head (it stays a GTSRB classifier);

then hard negatives are mined with the model on whole GTSDB training frames, at their size and (others)
resized to full HD as a phone's frames are, and the model trained further;
the box rules (global NMS overlap, parts bonus, parts suppression) by validation mAP and t_c per class
by best F1 on validation frames from two renderers: scenes rendered on GTSDB 400-499 and a simulated
tour (seed 404), plus the GTSDB frames 400-499 at full HD that show no catalogue sign (12 without any
sign, 84 with only other signs: their boxes are false positives for t_c; they have no mAP, so the box
rules are chosen on the other two).
The window gate is the baseline model's (it was trained on true sign windows, whatever scores them next).

Evaluated beside the baseline (default: the shipped model) as ``geosigns detect`` runs: rendered test
scenes on GTSDB 500-599, real GTSDB frames with DE:267, the sample tour, and the GTSDB frames 500-599
without a catalogue sign resized to full HD (false boxes per frame): the 55 with no sign at all, and the
41 with only other signs.

Reads ../shared (beside the repository; skips with a message when it is missing); writes the model under
--work and, with --ship, to geosigns/data/models. Output: finetuned.json / finetuned.md next to this file.

    python benchmarks/default_model/build_finetuned.py --ship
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

import torch

from geosigns.catalogue import Catalogue, load_catalogue
from geosigns.config import DetectConfig
from geosigns.detect.features import load_feature_net
from geosigns.detect.model import DetectorModel, default_model_path, load_model, save_model
from geosigns.evaluate.detection import fmt
from geosigns.evaluate.labelled import LabelledImage, Sets, score_sets, score_table
from geosigns.provenance import finite, git_revision
from geosigns.train import default_model as dm
from geosigns.train import synth
from geosigns.train.examples import ExampleSet
from geosigns.train.feature_net import evaluate_feature_net
from geosigns.train.finetune import (
    FinetuneConfig,
    FinetuneData,
    FinetuneRecipe,
    gtsrb_canvases,
    train_finetuned,
)
from geosigns.train.thresholds import (
    PART_BONUS_CHOICES,
    Thresholds,
    tune_box_rules,
    tune_thresholds,
    validation_groups,
)

log = logging.getLogger("default_model.finetuned")

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SHARED = dm.SharedData(REPO / ".." / "shared")
SHIP_DIR = REPO / "geosigns" / "data" / "models"
SAMPLE_TOUR = REPO / "sample_tours" / "synthetic-ride"
FULL_HD = (1920, 1080)
VALIDATION_TOUR_SEEDS = (404,)
"""A simulated tour beside the rendered scenes in validation: box rules and t_c must suit both renderers
(the sample tour, seed 9, and the tours benchmark's seeds are never used here)."""


def build(
    args: argparse.Namespace,
    catalogue: Catalogue,
    baseline: DetectorModel,
    validation: list[LabelledImage],
    recipe: FinetuneRecipe,
    command: str,
    started: float,
    start: DetectorModel | None = None,
) -> DetectorModel:
    """The data of the module docstring through :func:`train_finetuned`; GTSRB accuracy recorded.
    ``start`` (a model this script built with the same data options) skips the first round and mines
    once more, on ``--mine-more`` other frames too."""
    feature_net, feature_info = load_feature_net()
    train_numbers = SHARED.split(dm.TRAIN_FRAMES, args.train_frames)
    train_bg = synth.gtsdb_backgrounds(SHARED.gtsdb, train_numbers)
    rendered = dm.rendered_windows(args.per_class, catalogue, train_bg, SHARED)
    real = dm.gtsrb_windows(SHARED, args.gtsrb_267, args.gtsrb_other)
    frames = dm.frame_windows(train_bg, args.frame_windows)
    windows = ExampleSet.concat([rendered, real, frames])
    log.info("windows: %s (%.0f s)", windows.counts(), time.time() - started)
    joint = gtsrb_canvases(SHARED.gtsrb, args.gtsrb_joint, dm.SEED, feature_info.class_ids)
    step = max(1, len(train_numbers) // max(1, args.mine_frames))
    native = train_numbers[::step][: args.mine_frames]
    mining = dm.real_sign_frames(SHARED, native)
    native_n = len(mining)
    taken = set(native)
    if args.mine_full_hd:  # other training frames, upscaled as a phone's frames are (halfway between)
        others = [n for n in train_numbers[step // 2 :: step] if n not in taken]
        full_hd = others[: args.mine_full_hd]
        taken |= set(full_hd)
        mining += dm.resized_frames(dm.real_sign_frames(SHARED, full_hd), FULL_HD)
    first_round_n = len(mining)
    if start is not None and args.mine_more:  # the continued round also mines frames no round saw
        unseen = [n for n in train_numbers if n not in taken]
        rest = unseen[:: max(1, len(unseen) // args.mine_more)][: args.mine_more]
        mining += dm.real_sign_frames(SHARED, rest[0::2])
        mining += dm.resized_frames(dm.real_sign_frames(SHARED, rest[1::2]), FULL_HD)
    data_line = (
        f"../shared: {args.per_class} rendered images per class on {len(train_bg)} GTSDB training frames "
        f"(data/signs/DE-png and geosigns.simulate.drawings), {args.gtsrb_267} GTSRB-17 crops as DE:267, "
        f"{args.gtsrb_other} GTSRB crops per other class as other, {args.frame_windows} windows per "
        f"training frame, {len(joint.class_ids)} GTSRB crops for the 43-class head; hard negatives mined on "
        f"{native_n} whole training frames"
        + (f" and {first_round_n - native_n} more at full HD" if first_round_n > native_n else "")
        + (
            f"; continued from {start.provenance.get('command')!r} with one more round of hard negatives "
            f"mined by that model on the same frames and {len(mining) - first_round_n} others (half at "
            "full HD)"
            if start is not None
            else ""
        )
        + f"; {validation_line(validation)}"
    )
    record = {"summary": data_line, "counts": windows.counts()}
    data = FinetuneData(windows, validation, mining, joint, record)
    provenance = {"command": command, "data": data_line}
    model = train_finetuned(
        data, catalogue, feature_net, feature_info, dm.SCALES, baseline.gate, recipe, provenance, start
    )
    gtsrb_eval = evaluate_feature_net(model.feature_net, model.feature_info, SHARED.gtsrb)
    model = replace(
        model, provenance={**model.provenance, "gtsrb_test_accuracy": round(gtsrb_eval.accuracy, 4)}
    )
    return model


def catalogue_free_sets(limit: int) -> Sets:
    """The full-HD test frames without a catalogue sign, the sign-free ones first (the issue's goal is
    counted on them), then those with only other signs; ``limit`` frames in all."""
    sign_free = dm.sign_free_frames(SHARED, dm.TEST_FRAMES, FULL_HD)
    names = {im.name for im in sign_free}
    other = [
        im
        for im in dm.sign_free_frames(SHARED, dm.TEST_FRAMES, FULL_HD, other_signs=True)
        if im.name not in names
    ]
    return {
        "sign_free_full_hd": (sign_free[:limit], DetectConfig()),
        "other_signs_full_hd": (other[: max(0, limit - len(sign_free))], DetectConfig()),
    }


def validation_summary(validation: list[LabelledImage]) -> dict[str, int]:
    """Validation frames per source (the groups the box rules are chosen on)."""
    return {name: len(rows) for name, rows in validation_groups(validation).items()}


VALIDATION_LINE = "box rules and t_c on"


def validation_line(validation: list[LabelledImage]) -> str:
    """The validation part of a model's data line."""
    n = validation_summary(validation)
    frames = f"GTSDB {dm.VAL_FRAMES.start}-{dm.VAL_FRAMES.stop - 1}"
    return (
        f"{VALIDATION_LINE} {len(validation)} validation frames ({n.get('val', 0)} rendered scenes on "
        f"{frames}, {sum(v for k, v in n.items() if k.startswith('sim-'))} frames of a simulated tour, "
        f"{n.get('gtsdb', 0)} {frames} frames at full HD without a catalogue sign)"
    )


def retune(
    model: DetectorModel,
    catalogue: Catalogue,
    validation: list[LabelledImage],
    command: str,
    keep_box_rules: bool = False,
    recipe: FinetuneRecipe | None = None,
) -> DetectorModel:
    """The network of an earlier build with the current catalogue (its parts) and pyramid (``dm.SCALES``),
    and the box rules re-tuned as ``recipe`` says (parts bonus choices, false-box budget, t_c shrinkage;
    default: the library's recipe); with ``keep_box_rules`` only t_c, under the box rules and box fit the
    model has."""
    recipe = recipe or FinetuneRecipe()
    current = model.with_net(catalogue=catalogue, scales=dm.SCALES)
    finetune_record = dict(current.provenance.get("finetune", {}))
    tuning = {
        "false_box_budget": recipe.false_box_budget,
        "shrink_boxes": recipe.shrink_boxes,
        "beta": recipe.t_c_beta,
    }
    if keep_box_rules:
        tuned, thresholds, how = tune_thresholds(current, validation, **tuning)
        rules = {
            **finetune_record.get("box_rules", {}),
            **how,
            "kept": "box rules and box fit of the model retuned; t_c re-tuned",
        }
    else:
        bonus = PART_BONUS_CHOICES[recipe.part_bonus]
        tuned, thresholds, rules = tune_box_rules(current, validation, **tuning, bonus_choices=bonus)
    record = {**finetune_record, "thresholds": thresholds.record(), "box_rules": rules}
    training = str(tuned.provenance.get("data", "")).split(f"; {VALIDATION_LINE}")[0]
    return tuned.with_net(  # save_model writes NaN in the record as null
        provenance={
            **tuned.provenance,
            "data": f"{training}; {validation_line(validation)}",
            "finetune": record,
            "metrics": {"validation": {"map": round(thresholds.mean_ap, 4)}},
            "retuned": {
                "validation": validation_summary(validation),
                "command": command,
                "git_revision": git_revision(),
                "from": str(model.provenance.get("command")),
            },
        }
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "geosigns-finetuned")
    parser.add_argument("--per-class", type=int, default=800, help="rendered training images per class")
    parser.add_argument("--train-frames", type=int, default=None, help="limit the GTSDB training frames")
    parser.add_argument("--frame-windows", type=int, default=60, help="background windows per frame")
    parser.add_argument("--gtsrb-267", type=int, default=1500, help="real GTSRB-17 windows (DE:267)")
    parser.add_argument("--gtsrb-other", type=int, default=60, help="real GTSRB windows per other class")
    parser.add_argument("--gtsrb-joint", type=int, default=20000, help="GTSRB crops for the 43-class head")
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--mine-frames", type=int, default=40, help="whole training frames to mine on")
    parser.add_argument(
        "--mine-full-hd",
        type=int,
        default=40,
        help="other whole training frames, resized to full HD, to mine on as well (a phone frame's false "
        "boxes are not those of GTSDB's 1360x800)",
    )
    parser.add_argument("--mine-limit", type=int, default=4000)
    parser.add_argument(
        "--continue-from",
        type=Path,
        default=None,
        help="a model this script built with the same data options: skip its first round and mine once "
        "more with it (on the first round's frames and --mine-more others), then train --mine-epochs more",
    )
    parser.add_argument(
        "--mine-more",
        type=int,
        default=120,
        help="with --continue-from: other training frames to mine on, half of them at full HD",
    )
    parser.add_argument("--mine-epochs", type=int, default=2)
    parser.add_argument("--val-scenes", type=int, default=40)
    parser.add_argument(
        "--val-tour-frames",
        type=int,
        default=240,
        help="validation frames of a simulated tour (60 frames pass only 6 posts: too few to choose the "
        "parts bonus on)",
    )
    parser.add_argument(
        "--val-sign-free",
        type=int,
        default=96,
        help="GTSDB validation frames (400-499, full HD) with no catalogue sign: their boxes are false "
        "positives for t_c",
    )
    parser.add_argument("--test-scenes", type=int, default=60)
    parser.add_argument(
        "--sign-free",
        type=int,
        default=96,
        help="full-HD test frames (500-599) with no catalogue sign to score (the sign-free ones first)",
    )
    parser.add_argument("--tour-step", type=int, default=1, help="score every n-th sample-tour frame")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--baseline", type=Path, default=None, help="model to compare with (default: shipped)"
    )
    parser.add_argument(
        "--retune",
        type=Path,
        default=None,
        help="a model built by this script: keep its network, take the current catalogue and pyramid and "
        "re-tune the box rules (NMS overlap, parts bonus/suppression, t_c) on validation, then evaluate "
        "(no training)",
    )
    parser.add_argument(
        "--keep-box-rules",
        action="store_true",
        help="with --retune: keep the model's box rules and box fit, re-tune t_c alone",
    )
    parser.add_argument(
        "--part-bonus",
        choices=sorted(PART_BONUS_CHOICES),
        default=FinetuneRecipe.part_bonus,
        help="the parts bonus: off (the recipe's default), on, or auto (chosen by validation mAP)",
    )
    parser.add_argument(
        "--false-box-budget",
        type=float,
        default=FinetuneRecipe.false_box_budget,
        help="false boxes per sign-free validation frame that t_c may leave (the recipe's default)",
    )
    parser.add_argument(
        "--t-c-beta",
        type=float,
        default=FinetuneRecipe.t_c_beta,
        help="t_c by the best F-beta per class before the false-box budget (the recipe's default)",
    )
    parser.add_argument("--no-baseline", action="store_true", help="score the new model only")
    parser.add_argument("--ship", action="store_true", help="also write the model to geosigns/data/models")
    args = parser.parse_args(argv)
    if not args.t_c_beta > 0:
        parser.error(f"--t-c-beta must be > 0, not {args.t_c_beta}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    if (skip := SHARED.skip_line()) is not None:
        print(skip)
        return 0
    torch.set_num_threads(args.threads)
    started = time.time()
    command = " ".join(
        [
            "python",
            "benchmarks/default_model/build_finetuned.py",
            *(argv if argv is not None else sys.argv[1:]),
        ]
    )
    revision = git_revision()
    work: Path = args.work
    work.mkdir(parents=True, exist_ok=True)
    catalogue = load_catalogue()
    baseline = load_model(args.baseline or default_model_path())  # read before --ship replaces it

    val_bg = synth.gtsdb_backgrounds(SHARED.gtsdb, SHARED.split(dm.VAL_FRAMES, args.val_scenes))
    validation = dm.eval_scenes(val_bg, catalogue, dm.VALIDATION_SEED, work / "val", SHARED)
    validation += dm.simulated_frames(work, args.val_tour_frames, VALIDATION_TOUR_SEEDS)
    # most frames of a ride show no sign: without such frames the best F1 ignores their false boxes
    validation += dm.sign_free_frames(SHARED, dm.VAL_FRAMES, FULL_HD, other_signs=True)[: args.val_sign_free]
    recipe = FinetuneRecipe(
        finetune=FinetuneConfig(epochs=args.epochs, seed=dm.SEED, n_threads=args.threads),
        mine_limit=args.mine_limit,
        mine_epochs=args.mine_epochs,
        false_box_budget=args.false_box_budget,
        t_c_beta=args.t_c_beta,
        part_bonus=args.part_bonus,
    )
    if args.retune is not None:
        model = retune(load_model(args.retune), catalogue, validation, command, args.keep_box_rules, recipe)
    else:
        start = None if args.continue_from is None else load_model(args.continue_from)
        model = build(args, catalogue, baseline, validation, recipe, command, started, start)
    build_s = round(time.time() - started)
    finetune_record = model.provenance["finetune"]
    validation_map = model.provenance["metrics"]["validation"]["map"]
    gtsrb_accuracy = model.provenance["gtsrb_test_accuracy"]
    data_line = model.provenance["data"]
    save_model(model, work / "model")
    log.info("built in %d s; validation mAP %.3f; GTSRB %.4f", build_s, validation_map, gtsrb_accuracy)

    test_bg = synth.gtsdb_backgrounds(SHARED.gtsdb, SHARED.split(dm.TEST_FRAMES, args.test_scenes))
    sets: Sets = {
        "test": (dm.eval_scenes(test_bg, catalogue, dm.TEST_SEED, work / "test", SHARED), DetectConfig()),
        "real_gtsdb_267": (dm.real_267_images(SHARED), dm.GTSDB_DETECT),
        "real_gtsdb_267_model_pyramid": (dm.real_267_images(SHARED), DetectConfig()),
        "sample_tour": (dm.tour_frames(SAMPLE_TOUR, args.tour_step), DetectConfig()),
        **catalogue_free_sets(args.sign_free),
    }
    results = {"new": score_sets(model, sets)}
    if not args.no_baseline:
        results["baseline"] = score_sets(baseline, sets)
    report = finite(
        {
            "command": command,
            "git_revision": revision,
            "build_seconds": build_s,
            "seconds": round(time.time() - started),
            "data": data_line,
            "sets": {
                name: {"images": len(images), "boxes": int(sum(len(i.truth) for i in images))}
                for name, (images, _) in sets.items()
            },
            "new": {
                "validation_map": validation_map,
                "thresholds": finetune_record["thresholds"],
                "gtsrb_test_accuracy": gtsrb_accuracy,
                "rounds": finetune_record.get("rounds"),
                "mined": finetune_record.get("mined"),
                "train_counts": model.provenance["train_counts"],
                "path": str(work / "model"),
                "recipe": finetune_record.get("recipe"),
                "box_rules": {k: v for k, v in finetune_record["box_rules"].items() if k != "map_per_rule"},
            },
            "baseline": {
                "path": str(args.baseline or "shipped (geosigns/data/models)"),
                "command": baseline.provenance.get("command"),
                "combine": baseline.combine,
            },
            "results": results,
        }
    )
    if args.ship:
        save_model(model, SHIP_DIR)
        report["shipped"] = str(SHIP_DIR.relative_to(REPO))
    (HERE / "finetuned.json").write_text(
        json.dumps(report, indent=2, sort_keys=True) + "\n", encoding="utf-8"
    )
    (HERE / "finetuned.md").write_text(markdown(report), encoding="utf-8")
    log.info("done in %.0f s", time.time() - started)
    return 0


def markdown(report: dict[str, Any]) -> str:
    new = report["new"]
    lines = [
        "# Trained detector: CNN^F fine-tuned on rendered windows, against the baseline",
        "",
        f"Command: `{report['command']}` (revision {report['git_revision'][:10]}; build "
        f"{report['build_seconds']} s, {report['seconds']} s with the evaluation, on the team's shared "
        "2-core CPU).",
        "",
        f"Data: {report['data']}.",
        "",
        f"Validation mAP {fmt(new['validation_map'])}; the fine-tuned CNN^F still classifies GTSRB test at "
        f"{100 * new['gtsrb_test_accuracy']:.2f} %. Baseline: {report['baseline']['path']} (head "
        f"{report['baseline']['combine']}). Box rules chosen on validation: "
        + ", ".join(f"{k} {v}" for k, v in new.get("box_rules", {}).items())
        + ".",
        "",
        "Both models run as `geosigns detect` does (gated); mAP over every candidate down to t_min "
        "(IoU > 0.5); "
        "P / R at each model's own t_c; false boxes = boxes at or above t_c matching no true box of their "
        "class, any class. `real_gtsdb_267`: GTSDB frames with a DE:267 sign, the paper's pyramid from "
        "scale 1 (as the earlier reports); `_model_pyramid`: the model's own, as `geosigns detect` runs it. "
        "`sign_free_full_hd`: the GTSDB frames 500-599 without an annotated sign, resized to 1920×1080; "
        "`other_signs_full_hd`: those showing only signs outside the catalogue (every box on them is false).",
        "",
    ]
    lines += score_table(report["sets"], report["results"], ("baseline", "new"))
    for name in ("test", "real_gtsdb_267"):
        r = report["results"]["new"][name]
        lines += [
            "",
            f"## New model per class: {name}",
            "",
            "| class | AP | P | R | truth |",
            "|---|---|---|---|---|",
        ]
        for code, c in r["per_class"].items():
            lines.append(
                f"| {code} | {fmt(c.get('ap'))} | {fmt(c.get('precision'))} | {fmt(c.get('recall'))} | "
                f"{c.get('n_truth')} |"
            )
    lines += ["", "## New model: t_c per class (validation)", "", *Thresholds.table(new["thresholds"])]
    if report.get("shipped"):
        lines += ["", f"Shipped to `{report['shipped']}`."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
