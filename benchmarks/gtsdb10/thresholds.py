"""GTSDB-10: how the rule that picks t_c shapes ``geosigns detect``'s final boxes.

``run.py`` scores every candidate down to t_min (ranked mAP); ``geosigns detect`` reports only boxes at or
above each class's t_c, so the mAP of its final boxes is the ranked curve cut at t_c's recall. With best F1
on ~7 validation boxes per class the cut is noisy and often high (an outside run: 0.851 ranked, 0.754
final). This script runs the committed default model (``model/``) once over the validation and test
images of ``results.json``'s split, caches the boxes, and compares t_c rules chosen on validation only:
final-box mAP, precision and recall at t_c, and false boxes per test image without a target sign; then
the same rules on five other splits of those images (``fold_scores``), since one split's 100 validation
images move the final mAP by ±0.03. ``--write-model`` stores the default rule's t_c (best F2 since
session 23) in the model.

Reads ``../shared`` beside the repository (GTSDB) and exits with a ``skip:`` line when it is missing.

    python benchmarks/gtsdb10/thresholds.py [--cache /tmp/gtsdb10-thresholds] [--write-model]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from run import T_C_BETA  # this folder's run.py: the rule it builds the model with

from geosigns.detect.boxes import Boxes
from geosigns.detect.model import load_model, save_model
from geosigns.evaluate.detection import (
    all_false_positives,
    best_f1_threshold,
    boxes_from_json,
    boxes_to_json,
    final_average_precision,
    fmt,
    rank_class,
    score_detections,
    truth_boxes,
)
from geosigns.evaluate.labelled import LabelledImage, detect_labelled
from geosigns.provenance import git_revision
from geosigns.train.synth import read_gtsdb_boxes
from geosigns.train.thresholds import (
    FALSE_BOX_BUDGET,
    SHRINK_BOXES,
    Thresholds,
    cap_false_boxes,
    f1_at,
    tune_on_detections,
)

log = logging.getLogger("gtsdb10.thresholds")

HERE = Path(__file__).resolve().parent
GTSDB = HERE.parents[1] / ".." / "shared" / "data" / "gtsdb"
TARGETS = ("1", "2", "11", "12", "13", "14", "17", "18", "25", "38")


def read_truth() -> dict[int, list[tuple[tuple[float, float, float, float], str]]]:
    """Target boxes per GTSDB image (the library's reader: exclusive right / bottom edges)."""
    return {
        n: [(box, str(c)) for box, c in boxes if str(c) in TARGETS]
        for n, boxes in read_gtsdb_boxes(GTSDB / "gt.txt").items()
    }


def images(numbers: Sequence[int], truth: dict[int, list[tuple[Any, str]]]) -> list[LabelledImage]:
    return [
        LabelledImage(f"{n:05d}", truth_boxes(truth.get(n, [])), path=GTSDB / f"{n:05d}.jpg") for n in numbers
    ]


def network_digest(model_dir: Path) -> str:
    """SHA-256 of a model's tensors (not its metadata: t_c may change, the boxes down to t_min do not)."""
    from safetensors.numpy import load_file

    digest = hashlib.sha256()
    for name, array in sorted(load_file(str(model_dir / "detector.safetensors")).items()):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def cached_boxes(model_dir: Path, frames: list[LabelledImage], cache: Path) -> list[Boxes]:
    """Every box down to t_min after NMS (``detect --all-candidates``), one JSON file per image."""
    model = load_model(model_dir)
    cache.mkdir(parents=True, exist_ok=True)
    stamp, network = cache / "network.sha256", network_digest(model_dir)
    if stamp.exists() and stamp.read_text() != network:
        raise SystemExit(f"error: {cache} holds boxes of another network; pass a new --cache")
    stamp.write_text(network)
    out, started = [], time.time()
    for k, frame in enumerate(frames):
        path = cache / f"{frame.name}.json"
        if not path.exists():
            path.write_text(json.dumps(boxes_to_json(detect_labelled(model, [frame])[0])))
            if k % 25 == 0:
                log.info("%d / %d images (%.0f s)", k + 1, len(frames), time.time() - started)
        out.append(boxes_from_json(json.loads(path.read_text())))
    return out


def within_one_se(boxes: Sequence[Boxes], truths: Sequence[Boxes], free: list[int]) -> Thresholds:
    """Tried and not adopted: per class the lowest cut whose F1 is within one standard error,
    sqrt(F1 (1 - F1) / n), of the best."""
    values = {}
    for code in TARGETS:
        r = rank_class(boxes, truths, code)
        t, best = best_f1_threshold(r)
        if np.isfinite(t):
            cuts = np.append(r.scores[1:] != r.scores[:-1], True)
            ok = [
                k
                for k in np.flatnonzero(cuts)
                if f1_at(r, r.scores[k]) >= best - np.sqrt(best * (1 - best) / r.n_truth)
            ]
            t = float(r.scores[max(ok)])
        values[code] = t
    base = tune_on_detections(boxes, truths, list(TARGETS), shrink_boxes=0.0)
    return Thresholds(
        {c: v if np.isfinite(v) else base.values[c] for c, v in values.items()}, base.f1, base.source, base.ap
    )


def rule(
    shrink_boxes: float, budget: bool, beta: float = 1.0
) -> Callable[[Sequence[Boxes], Sequence[Boxes], list[int]], Thresholds]:
    """t_c on validation: best F1 (F-beta) per class shrunk toward the pooled cut, optionally capped by
    the false-box budget on the validation images without a target sign."""

    def tune(boxes: Sequence[Boxes], truths: Sequence[Boxes], free: list[int]) -> Thresholds:
        t = tune_on_detections(boxes, truths, list(TARGETS), shrink_boxes=shrink_boxes, beta=beta)
        return cap_false_boxes(t, boxes, truths, FALSE_BOX_BUDGET, free) if budget else t

    return tune


DEFAULT = f"best F2, shrunk, {SHRINK_BOXES:g} boxes (the default since session 23)"
RULES = {
    "best F1 per class (the paper; the rule before session 12)": rule(0.0, False),
    "pooled: one best-F1 cut for all classes": rule(1e12, False),
    "shrunk, 10 boxes": rule(10.0, False),
    f"shrunk, {SHRINK_BOXES:g} boxes (the default of sessions 12-22)": rule(SHRINK_BOXES, False),
    "shrunk, 30 boxes": rule(30.0, False),
    f"shrunk, {SHRINK_BOXES:g} boxes + false-box budget": rule(SHRINK_BOXES, True),
    "lowest cut within 1 SE of best F1 (tried)": within_one_se,
    f"best F1.5, shrunk, {SHRINK_BOXES:g} boxes": rule(SHRINK_BOXES, False, beta=1.5),
    DEFAULT: rule(SHRINK_BOXES, False, beta=T_C_BETA),
    f"best F2, shrunk, {SHRINK_BOXES:g} boxes + false-box budget": rule(SHRINK_BOXES, True, beta=2.0),
    "best F2 per class, no shrinking": rule(0.0, False, beta=2.0),
    f"best F3, shrunk, {SHRINK_BOXES:g} boxes": rule(SHRINK_BOXES, False, beta=3.0),
}
N_FOLDS = 5


def fold_scores(
    boxes: Sequence[Boxes], truths: Sequence[Boxes], seed: int = 0
) -> dict[str, dict[str, list[float]]]:
    """Each rule tuned on one fifth of the images (validation-sized) and scored on the other four fifths,
    for every fifth: how much of a rule's figure is its one split's luck."""
    order = np.random.default_rng(seed).permutation(len(boxes))
    out: dict[str, dict[str, list[float]]] = {
        name: {"map_final": [], "precision": [], "recall": [], "false_boxes": []} for name in RULES
    }
    for fold in np.array_split(order, N_FOLDS):
        rest = np.setdiff1d(order, fold)
        tune_b, tune_t = [boxes[i] for i in fold], [truths[i] for i in fold]
        score_b, score_t = [boxes[i] for i in rest], [truths[i] for i in rest]
        tune_free = [j for j, t in enumerate(tune_t) if len(t) == 0]
        score_free = [j for j, t in enumerate(score_t) if len(t) == 0]
        for name, tune in RULES.items():
            s = final_scores(score_b, score_t, tune(tune_b, tune_t, tune_free), score_free)
            row = out[name]
            row["map_final"].append(s["map_final"])
            row["precision"].append(s["precision"])
            row["recall"].append(s["recall"])
            row["false_boxes"].append(s["false_boxes_per_target_free_image"])
    return out


def final_scores(
    boxes: Sequence[Boxes], truths: Sequence[Boxes], t: Thresholds, free: list[int]
) -> dict[str, Any]:
    """:func:`~geosigns.evaluate.detection.score_detections` at t_c (ranked AP, precision / recall),
    with each class's AP over its final boxes (those at or above t_c) and the false boxes per image
    without a target sign."""
    scored = score_detections(boxes, truths, TARGETS, t.values)
    for code, row in scored["per_class"].items():
        row.update(
            t_c=round(t.values[code], 4),
            ap_final=round(final_average_precision(rank_class(boxes, truths, code), t.values[code]), 4),
        )
    false_free = all_false_positives([boxes[i] for i in free], [truths[i] for i in free], t.values)
    return {
        "map_final": round(float(np.mean([v["ap_final"] for v in scored["per_class"].values()])), 4),
        "map_ranked": scored["map"],
        "recall": scored["recall"],
        "precision": scored["precision"],
        "false_boxes_per_target_free_image": round(false_free / len(free), 4) if free else float("nan"),
        "per_class": scored["per_class"],
    }


def report(results: dict[str, Any]) -> str:
    lines = [
        "# GTSDB-10: the t_c rule and `geosigns detect`'s final boxes (thresholds.py)",
        "",
        f"Model `{results['model']}/`; t_c chosen on the "
        f"{results['n_val']} validation images only, scored on the {results['n_test']} test images "
        f"({results['n_test_boxes']} target boxes; {results['n_test_free']} without a target sign) of "
        "`results.json`'s split. *final mAP*: AP of the boxes at or above t_c (what `geosigns detect` "
        "prints); *ranked*: all candidates down to t_min (`results.md`). The false-box budget "
        f"({FALSE_BOX_BUDGET} per frame) counts the {results['n_val_free']} validation images without a "
        "target sign.",
        "",
        "| rule | final mAP | ranked mAP | recall at t_c | precision at t_c | false boxes per "
        "target-free image |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in results["rules"].items():
        lines.append(
            f"| {name} | {fmt(r['map_final'])} | {fmt(r['map_ranked'])} | {fmt(r['recall'])} | "
            f"{fmt(r['precision'])} | {fmt(r['false_boxes_per_target_free_image'], 2)} |"
        )
    lines += ["", "Per class (recall at t_c / final AP):", ""]
    names = list(results["rules"])
    lines += ["| class | boxes | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for code in TARGETS:
        cells = []
        for name in names:
            c = results["rules"][name]["per_class"].get(code)
            cells.append("–" if c is None else f"{fmt(c['recall'], 2)} / {fmt(c['ap_final'], 2)}")
        n = results["n_test_boxes_per_class"].get(code, 0)
        lines.append(f"| {code} | {n} | " + " | ".join(cells) + " |")
    folds = results.get("folds")
    if folds:
        lines += [
            "",
            f"**{N_FOLDS} other splits**: the {results['n_val'] + results['n_test']} validation and test "
            f"images shuffled (seed 0) into {N_FOLDS} fifths; each rule tuned on one fifth (as many images "
            "as the validation split) and scored on the other four, for every fifth. Mean ± standard "
            "deviation over the five (final mAP per fifth in brackets):",
            "",
            "| rule | final mAP | precision at t_c | recall at t_c | false boxes per target-free image |",
            "|---|---|---|---|---|",
        ]
        for name, f in folds.items():
            per = " ".join(f"{v:.3f}" for v in f["map_final"])
            lines.append(
                f"| {name} | {np.mean(f['map_final']):.3f} ± {np.std(f['map_final']):.3f} ({per}) | "
                f"{np.mean(f['precision']):.3f} | {np.mean(f['recall']):.3f} | "
                f"{np.mean(f['false_boxes']):.2f} |"
            )
    lines += ["", f"Command: `{results['command']}`; git revision {results['git_revision']}.", ""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cache", type=Path, default=Path("/tmp/gtsdb10-thresholds"))
    parser.add_argument("--model", type=Path, default=HERE / "model")
    parser.add_argument("--out", type=Path, default=HERE / "thresholds")
    parser.add_argument(
        "--write-model",
        action="store_true",
        help="store the default rule's t_c in --model's detector.json (the thresholds it ships with)",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    if not (GTSDB / "gt.txt").exists():
        print(f"skip: GTSDB not found at {GTSDB.resolve()} (../shared beside the repository)")
        return 0
    split = json.loads((HERE / "results.json").read_text())["split"]
    truth = read_truth()
    val = images(split["validation_images"], truth)
    test = images(split["test_images"], truth)
    boxes = cached_boxes(args.model, val + test, args.cache)
    val_boxes, test_boxes = boxes[: len(val)], boxes[len(val) :]
    val_truth, test_truth = [im.truth for im in val], [im.truth for im in test]
    val_free = [i for i, t in enumerate(val_truth) if len(t) == 0]
    test_free = [i for i, t in enumerate(test_truth) if len(t) == 0]
    results: dict[str, Any] = {
        "model": str(args.model.relative_to(HERE) if args.model.is_relative_to(HERE) else args.model),
        "n_val": len(val),
        "n_val_free": len(val_free),
        "n_test": len(test),
        "n_test_free": len(test_free),
        "n_test_boxes": int(sum(len(t) for t in test_truth)),
        "n_test_boxes_per_class": {c: int(sum((t.labels == c).sum() for t in test_truth)) for c in TARGETS},
        "rules": {},
        "command": "python benchmarks/gtsdb10/thresholds.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "git_revision": git_revision(),
    }
    chosen: Thresholds | None = None
    for name, tune in RULES.items():
        t = tune(val_boxes, val_truth, val_free)
        results["rules"][name] = final_scores(test_boxes, test_truth, t, test_free)
        if name == DEFAULT:
            chosen = t
    results["folds"] = fold_scores(val_boxes + test_boxes, val_truth + test_truth)
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(report(results))
    print(report(results))
    if args.write_model and chosen is not None:
        model = load_model(args.model)
        retuned = {
            "rule": f"best F{T_C_BETA:g} per class on the validation images (recall weighs "
            f"{T_C_BETA:g}x), shrunk toward the pooled best-F{T_C_BETA:g} cut ({SHRINK_BOXES:g} "
            "boxes weigh half)",
            "beta": T_C_BETA,
            "command": results["command"],
            "git_revision": results["git_revision"],
            "per_class": chosen.record(),
        }
        model = model.with_net(
            thresholds=dict(chosen.values), provenance={**model.provenance, "thresholds_retuned": retuned}
        )
        save_model(model, args.model)
        log.info("wrote the default rule's t_c into %s", args.model)
    return 0


if __name__ == "__main__":
    sys.exit(main())
