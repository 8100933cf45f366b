"""Build the shipped default detector (the paper's cyclist signs) and its report: 15 examples vs more.

There are no public photos of most of these signs, so examples are rendered from drawings (two per class:
the official drawing in ``../shared/data/signs/DE-png`` and the project's own, ``geosigns.simulate.drawings``,
which the simulator paints into sample tours) with :mod:`geosigns.train.synth`, composited onto GTSDB
street frames. DE:267 exists in GTSRB (class 17): half of its examples are real GTSRB crops, one per
physical sign (track). Everything else the forest sees is a negative: 2,000 random background patches
(the paper), real GTSDB signs of other classes and rendered non-target signs as ``other``, and one round of
hard negatives mined from the training frames.

GTSDB frames are split by number: 0–399 training backgrounds, 400–499 validation (per-class thresholds by
best F1, choice of the head), 500–599 test. Frames showing a GTSRB-17 (= DE:267) sign are kept out of all
three; they score DE:267 on real photos instead.

Reads ../shared (beside the repository) and writes its datasets under --work (outside the repository).
Output: report.json and report.md next to this script; with --ship N, the N-example model in
geosigns/data/models (what ``geosigns.detect.load_model(None)`` reads).

    python benchmarks/default_model/build.py --sizes 15,50,200 --ship 15
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from geosigns.catalogue import Catalogue, load_catalogue
from geosigns.config import DetectConfig
from geosigns.detect import boxes as bx
from geosigns.detect.detector import model_scales
from geosigns.detect.fcn import ScaleMap, combine_probabilities, feature_maps
from geosigns.detect.features import SIGN_FRACTION, load_feature_net
from geosigns.detect.forest import ForestConfig
from geosigns.detect.model import BACKGROUND, OTHER, DetectorModel, ScaleConfig, save_model
from geosigns.evaluate import detection as ev
from geosigns.images import read_image
from geosigns.provenance import git_revision
from geosigns.train import synth
from geosigns.train.detector import TrainConfig, train_detector
from geosigns.train.examples import ExampleSet, crop_window, read_box_csv, sample_background

log = logging.getLogger("default_model")

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SHARED = REPO / ".." / "shared"
GTSDB = SHARED / "data" / "gtsdb"
GTSRB = SHARED / "data" / "gtsrb"
SIGNS_PNG = SHARED / "data" / "signs" / "DE-png"
SHIP_DIR = REPO / "geosigns" / "data" / "models"

GTSRB_267 = 17
TRAIN_FRAMES = range(0, 400)
VAL_FRAMES = range(400, 500)
TEST_FRAMES = range(500, 600)
EVAL_CROP_PX = (680, 400)
"""Validation/test scenes are a random 680×400 part (a quarter) of a GTSDB frame: more, cheaper frames."""
SIGNS_PER_SCENE = (2, 4)
SCALES = ScaleConfig(first_scale=1.6, n_scales=8, factor=1.3)
"""The shipped pyramid: windows of 20–125 px, i.e. sign boxes of 15–94 px, so that the 11–30 px signs of
phone frames (960×540 sample tours) are found, up to signs of about 130 px (matched at IoU > 0.5)."""
GTSDB_DETECT = DetectConfig(first_scale=1.0)
"""Real GTSDB frames (1360×800, signs 16–128 px) are scanned with the paper's pyramid from scale 1."""
SYNTH = synth.SynthConfig(sign_width_px=(11.0, 110.0))
N_BACKGROUND = 2000
MINE_PER_MODEL = 1000
VARIANTS = ("forest", "head", "mean", "geomean")
"""Class probabilities from the paper's forest, a linear head on the same features, or their arithmetic or
geometric mean."""
SEED = 0


@dataclass(frozen=True)
class EvalImage:
    name: str
    rgb: np.ndarray
    truth: bx.Boxes


def sign_templates(catalogue: Catalogue) -> list[synth.Template]:
    """Two drawings per class: the official one (../shared) and the project's own (what sample tours show)."""
    from geosigns.simulate import drawings

    out = []
    for sign in catalogue.signs:
        assert sign.template is not None
        png = SIGNS_PNG / Path(sign.template).with_suffix(".png").name
        out.append(synth.template_from_png(png, sign.code))
        rgba = cv2.cvtColor(np.ascontiguousarray(drawings.draw_sign(sign)), cv2.COLOR_BGRA2RGBA)
        out.append(synth.Template(sign.code, rgba, f"geosigns.simulate.drawings:{sign.code}"))
    return out


def distractor_templates(catalogue: Catalogue) -> list[synth.Template]:
    """The other signs drawn in ../shared (205, 206, 250, 254, 350, 357, 1000-33, ...): hard negatives."""
    own = {Path(s.template).with_suffix(".png").name for s in catalogue.signs if s.template}
    return [synth.template_from_png(p, OTHER) for p in sorted(SIGNS_PNG.glob("*.png")) if p.name not in own]


def gtsrb17_rows(n: int, seed: int) -> list[tuple[str, int, int, int, int, str]]:
    """n real GTSRB-17 crops as box rows (exclusive corners), one per physical sign (track) while tracks
    last; crop i depends only on (seed, i), so smaller sets are the start of larger ones."""
    with (GTSRB / "Train.csv").open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["ClassId"]) == GTSRB_267]
    tracks: dict[str, list[dict[str, str]]] = {}
    for r in rows:
        tracks.setdefault(Path(r["Path"]).stem.split("_")[1], []).append(r)
    names = sorted(tracks)
    order = [names[i] for i in np.random.default_rng(seed).permutation(len(names))]
    out = []
    for i in range(n):
        track = tracks[order[i % len(order)]]
        r = track[int(synth.example_rng(seed, GTSRB_267, i).integers(len(track)))]
        box = (int(r["Roi.X1"]), int(r["Roi.Y1"]), int(r["Roi.X2"]) + 1, int(r["Roi.Y2"]) + 1)
        out.append((str((GTSRB / r["Path"]).resolve()), *box, "DE:267"))
    return out


def write_rows(path: Path, rows: Sequence[tuple[object, ...]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(synth.BOX_COLUMNS)
        writer.writerows(rows)
    return path


def training_examples(
    n: int, work: Path, catalogue: Catalogue, backgrounds: Sequence[synth.Background], cfg: synth.SynthConfig
) -> tuple[ExampleSet, dict[str, Any]]:
    """n examples per class: rendered (alternating the two drawings), DE:267 half real GTSRB crops."""
    codes = [*catalogue.codes, OTHER]
    signs = sign_templates(catalogue)
    others = distractor_templates(catalogue)
    n_real = n // 2
    rendered = [t for t in signs if t.code != "DE:267"]
    images = list(synth.synthesize(rendered, backgrounds, n, SEED, cfg, others))
    images += synth.synthesize(
        [t for t in signs if t.code == "DE:267"], backgrounds, n - n_real, SEED, cfg, others
    )
    folder = work / f"train-{n}"
    synth_csv = synth.write_box_dataset(images, folder, unlabelled_as=OTHER)
    real_csv = write_rows(folder / "gtsrb17.csv", gtsrb17_rows(n_real, SEED))
    examples = ExampleSet.concat([read_box_csv(synth_csv, codes), read_box_csv(real_csv, codes)])
    record = {
        "rendered_csv": str(synth_csv),
        "gtsrb17_csv": str(real_csv),
        "per_class": {c: k for c, k in examples.counts().items() if c != OTHER},
        "rendered_others": int(examples.counts().get(OTHER, 0)),
    }
    return examples, record


def gtsdb_other_signs(backgrounds: Sequence[synth.Background], work: Path) -> ExampleSet:
    """The real annotated GTSDB signs on the training frames (none is a target class there) as ``other``."""
    rows = [(str(Path(b.source).resolve()), *box, OTHER) for b in backgrounds for box in b.keep_clear]
    return read_box_csv(write_rows(work / "gtsdb-other.csv", rows), [OTHER])


def eval_scenes(
    backgrounds: Sequence[synth.Background],
    catalogue: Catalogue,
    cfg: synth.SynthConfig,
    seed: int,
    folder: Path,
) -> list[EvalImage]:
    """One scene per frame: a random quarter of it with 2–4 rendered target signs (and maybe a distractor)."""
    rng = np.random.default_rng(seed)
    crops = [random_crop(b, rng) for b in backgrounds]
    scenes = list(
        synth.synthesize_scenes(
            sign_templates(catalogue), crops, SIGNS_PER_SCENE, seed, cfg, distractor_templates(catalogue)
        )
    )
    synth.write_box_dataset(scenes, folder)  # for inspection and for `geosigns detect` by hand
    return [
        EvalImage(f"{folder.name}/{i:06d}", s.rgb, truth_boxes([(p.box_xyxy, p.code) for p in s.boxes]))
        for i, s in enumerate(scenes)
    ]


def random_crop(background: synth.Background, rng: np.random.Generator) -> synth.Background:
    h, w = background.rgb.shape[:2]
    cw, ch = EVAL_CROP_PX
    return background.crop(int(rng.integers(w - cw + 1)), int(rng.integers(h - ch + 1)), cw, ch)


def truth_boxes(items: Sequence[tuple[tuple[float, float, float, float], str]]) -> bx.Boxes:
    if not items:
        return bx.Boxes.empty()
    return bx.Boxes(
        np.array([b for b, _ in items], dtype=np.float64),
        np.ones(len(items)),
        np.array([c for _, c in items], dtype=object),
    )


def real_267_images() -> list[EvalImage]:
    """Every GTSDB frame that shows a GTSRB-17 sign; truth = those signs as DE:267."""
    gt = synth.read_gtsdb_boxes(GTSDB / "gt.txt")
    out = []
    for number in sorted(gt):
        boxes = [(b, "DE:267") for b, c in gt[number] if c == GTSRB_267]
        if boxes:
            rgb = read_image(GTSDB / f"{number:05d}.jpg")
            out.append(EvalImage(f"gtsdb/{number:05d}", rgb, truth_boxes(boxes)))
    return out


def variant_maps(model: DetectorModel, fmaps: Sequence[ScaleMap]) -> dict[str, list[ScaleMap]]:
    """Class probabilities of every variant from one set of feature maps (the forest is descended once)."""
    net = model.net
    out: dict[str, list[ScaleMap]] = {v: [] for v in VARIANTS}
    for fmap in fmaps:
        features = torch.from_numpy(fmap.values)
        dim, height, width = features.shape
        with torch.no_grad():
            assert net.forest is not None and net.head is not None
            forest = net.forest(features.reshape(dim, -1)).T.reshape(-1, height, width)
            head = torch.softmax(net.head(features[None])[0], dim=0)
        for name in VARIANTS:
            probs = {"forest": forest, "head": head}.get(name)
            if probs is None:
                probs = combine_probabilities(forest, head, name)
            out[name].append(ScaleMap(probs.numpy(), fmap.scale_x, fmap.scale_y))
    return out


def detect_all(
    models: dict[str, DetectorModel], images: Sequence[EvalImage], cfg: DetectConfig
) -> dict[str, dict[str, list[bx.Boxes]]]:
    """Untresholded boxes of every (model, variant) on every image; features computed once per image."""
    first = next(iter(models.values()))
    scales = model_scales(first, cfg)
    parts = {s.code: s.parts for s in first.catalogue.signs}
    out: dict[str, dict[str, list[bx.Boxes]]] = {m: {v: [] for v in VARIANTS} for m in models}
    for k, image in enumerate(images):
        fmaps = feature_maps(first.net.features, image.rgb, scales)
        for name, model in models.items():
            for variant, maps in variant_maps(model, fmaps).items():
                found = bx.select_boxes(
                    bx.candidates(maps, model.sign_columns, cfg.t_min),
                    parts,
                    model.class_nms_iou,
                    cfg.nms_iou,
                )
                out[name][variant].append(found)
        if k % 20 == 0:
            log.info("detected %d/%d images", k + 1, len(images))
    return out


def sign_window(box_xyxy: np.ndarray) -> tuple[float, float, float, float]:
    """The detection window around a box: the box is its central SIGN_FRACTION (crop convention)."""
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    cx, cy, half = (x1 + x2) / 2, (y1 + y2) / 2, max(x2 - x1, y2 - y1) / SIGN_FRACTION / 2
    return cx - half, cy - half, cx + half, cy + half


def mine_negatives(
    models: dict[str, DetectorModel],
    backgrounds: Sequence[synth.Background],
    n_frames: int,
    cfg: DetectConfig,
    seed: int,
) -> dict[str, ExampleSet]:
    """False detections on parts of training frames (away from their annotated signs) as background."""
    rng = np.random.default_rng(seed)
    picks = [
        random_crop(backgrounds[int(i)], rng) for i in rng.choice(len(backgrounds), n_frames, replace=False)
    ]
    images = [EvalImage(b.source, b.rgb, bx.Boxes.empty()) for b in picks]
    found = detect_all(models, images, cfg)
    mined = {}
    for name, model in models.items():
        candidates: list[tuple[float, np.ndarray]] = []
        for image, background, boxes in zip(images, picks, found[name][model.combine], strict=True):
            clear = np.array(background.keep_clear, dtype=np.float64).reshape(-1, 4)
            for xyxy, score in zip(boxes.xyxy, boxes.scores, strict=True):
                window = sign_window(xyxy)
                if len(clear) and (bx.iou_matrix(np.array([window]), clear) > 0).any():
                    continue
                candidates.append((float(score), crop_window(image.rgb, window)))
        candidates.sort(key=lambda item: -item[0])
        patches = [p for _, p in candidates[:MINE_PER_MODEL]]
        log.info("%s: mined %d hard negatives", name, len(patches))
        mined[name] = (
            ExampleSet(
                np.stack(patches),
                np.array([BACKGROUND] * len(patches), object),
                np.array(["mined"] * len(patches), object),
            )
            if patches
            else ExampleSet.empty()
        )
    return mined


def score(
    detections: Sequence[bx.Boxes],
    images: Sequence[EvalImage],
    codes: Sequence[str],
    thresholds: dict[str, float],
) -> dict[str, Any]:
    """AP per class (IoU > 0.5), mAP, and precision / recall / F1 at the thresholds."""
    truths = [im.truth for im in images]
    per_class: dict[str, Any] = {}
    for code in codes:
        ranked = ev.rank_class(detections, truths, code)
        if ranked.n_truth == 0:
            continue
        kept = ranked.scores >= thresholds.get(code, np.inf)
        tp = int(ranked.true_positive[kept].sum())
        n_det = int(kept.sum())
        precision = tp / n_det if n_det else float("nan")
        recall = tp / ranked.n_truth
        per_class[code] = {
            "ap": round(ev.average_precision(ranked), 4),
            "n_truth": ranked.n_truth,
            "precision": round(precision, 4),
            "recall": round(recall, 4),
            "false_positives": n_det - tp,
        }
    aps = [v["ap"] for v in per_class.values()]
    tp_all = sum(v["recall"] * v["n_truth"] for v in per_class.values())
    n_truth = sum(v["n_truth"] for v in per_class.values())
    fp_all = sum(v["false_positives"] for v in per_class.values())
    return {
        "map": round(float(np.mean(aps)), 4) if aps else float("nan"),
        "recall": round(tp_all / n_truth, 4) if n_truth else float("nan"),
        "precision": round(tp_all / (tp_all + fp_all), 4) if tp_all + fp_all else float("nan"),
        "false_positives_per_image": round(fp_all / len(images), 3),
        "n_images": len(images),
        "per_class": per_class,
    }


def all_false_positives(
    detections: Sequence[bx.Boxes], images: Sequence[EvalImage], thresholds: dict[str, float]
) -> int:
    """Boxes of any class above its threshold that match no truth box of that class (IoU > 0.5)."""
    n = 0
    for det, image in zip(detections, images, strict=True):
        t_c = np.array([thresholds.get(c, np.inf) for c in det.labels])
        kept = det.take(np.flatnonzero(det.scores >= t_c))
        for code in np.unique(kept.labels):
            ranked = ev.rank_class([kept], [image.truth], code)
            n += int((~ranked.true_positive).sum())
    return n


def tune_thresholds(
    detections: Sequence[bx.Boxes], images: Sequence[EvalImage], codes: Sequence[str]
) -> dict[str, float]:
    """t_c by the best F1 on validation (paper §VI-C).

    A class never found correctly on validation would get t_c = inf and never be reported; it gets the
    median of the other classes' thresholds instead (a small validation set must not switch a class off).
    """
    truths = [im.truth for im in images]
    tuned = {code: ev.best_f1_threshold(ev.rank_class(detections, truths, code))[0] for code in codes}
    finite_values = [t for t in tuned.values() if np.isfinite(t)]
    fallback = float(np.median(finite_values)) if finite_values else 0.5
    for code, t in tuned.items():
        if not np.isfinite(t):
            log.warning(
                "%s: no correct detection on validation; t_c = %.3f (median of the others)", code, fallback
            )
            tuned[code] = fallback
    return tuned


def evaluate(
    found_val: dict[str, dict[str, list[bx.Boxes]]],
    found_test: dict[str, dict[str, list[bx.Boxes]]] | None,
    found_real: dict[str, dict[str, list[bx.Boxes]]] | None,
    images: Mapping[str, Sequence[EvalImage]],
    codes: Sequence[str],
) -> dict[str, Any]:
    """Per (model, head): thresholds tuned on validation, then scores on validation, test and real 267."""
    results: dict[str, Any] = {}
    for name, by_variant in found_val.items():
        results[name] = {}
        for variant, d_val in by_variant.items():
            thresholds = tune_thresholds(d_val, images["val"], codes)
            r: dict[str, Any] = {
                "thresholds": {c: round(t, 4) for c, t in thresholds.items()},
                "validation": score(d_val, images["val"], codes, thresholds),
            }
            if found_test is not None:
                r["test"] = score(found_test[name][variant], images["test"], codes, thresholds)
            if found_real is not None:
                d_real = found_real[name][variant]
                r["real_gtsdb_267"] = {
                    **score(d_real, images["real"], ["DE:267"], thresholds),
                    "false_positives_all_classes": all_false_positives(d_real, images["real"], thresholds),
                }
            results[name][variant] = r
            log.info("%s/%s: %s", name, variant, {k: v.get("map") for k, v in r.items() if k != "thresholds"})
    return results


def ship(
    model: DetectorModel, result: dict[str, Any], variant: str, provenance: dict[str, Any]
) -> DetectorModel:
    """The model with the chosen head and its validation thresholds, written where load_model(None) looks."""
    shipped = model.with_net(
        combine=variant,
        thresholds={c: float(t) for c, t in result["thresholds"].items()},
        provenance={
            **model.provenance,
            **provenance,
            "metrics": {k: v for k, v in result.items() if k != "thresholds"},
        },
    )
    save_model(shipped, SHIP_DIR)
    return shipped


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="15,50,200", help="examples per class to compare, comma-separated")
    parser.add_argument(
        "--ship", type=int, default=None, help="write the model of this size to geosigns/data/models"
    )
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "geosigns-default-model")
    parser.add_argument(
        "--features", type=Path, default=None, help="feature network (default: the shipped one)"
    )
    parser.add_argument("--train-frames", type=int, default=None, help="limit the training frames used")
    parser.add_argument("--eval-frames", type=int, default=60, help="validation and test scenes each")
    parser.add_argument(
        "--mine-frames", type=int, default=40, help="training-frame parts to mine negatives on"
    )
    parser.add_argument("--real-frames", type=int, default=None, help="limit the real GTSDB-267 frames")
    parser.add_argument("--trees", type=int, default=100)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--colour-cells",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="colour-layout features beside relu3 (geosigns.detect.colour)",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    missing = [p for p in (GTSDB / "gt.txt", GTSRB / "Train.csv", SIGNS_PNG) if not p.exists()]
    if missing:
        print(f"skip: shared data not found ({', '.join(map(str, missing))}); see ../shared/README.md")
        return 0
    torch.set_num_threads(args.threads)
    sizes = sorted(int(s) for s in args.sizes.split(","))
    if args.ship is not None and args.ship not in sizes:
        parser.error(f"--ship {args.ship} must be one of --sizes")
    started = time.time()
    command = " ".join(
        ["python", "benchmarks/default_model/build.py", *(argv if argv is not None else sys.argv[1:])]
    )
    catalogue = load_catalogue()
    codes = catalogue.codes
    feature_net, feature_info = load_feature_net(args.features)
    cfg = SYNTH
    detect_cfg = DetectConfig()
    work: Path = args.work
    work.mkdir(parents=True, exist_ok=True)

    with_267 = {
        n
        for n, found in synth.read_gtsdb_boxes(GTSDB / "gt.txt").items()
        if any(c == GTSRB_267 for _, c in found)
    }
    train_numbers = [n for n in TRAIN_FRAMES if n not in with_267][: args.train_frames]
    train_bg = synth.gtsdb_backgrounds(GTSDB, train_numbers)
    val_bg = synth.gtsdb_backgrounds(GTSDB, [n for n in VAL_FRAMES if n not in with_267][: args.eval_frames])
    test_bg = synth.gtsdb_backgrounds(
        GTSDB, [n for n in TEST_FRAMES if n not in with_267][: args.eval_frames]
    )
    frame_paths = [Path(b.source) for b in train_bg]
    avoid = {Path(b.source): np.array(b.keep_clear, dtype=np.float64).reshape(-1, 4) for b in train_bg}
    negatives = sample_background(frame_paths, N_BACKGROUND, np.random.default_rng(SEED), avoid=avoid)
    real_others = gtsdb_other_signs(train_bg, work)
    log.info("%d background patches, %d real other signs", len(negatives), len(real_others))

    train_config = TrainConfig(
        forest=ForestConfig(n_trees=args.trees, class_weight="balanced_subsample", seed=SEED),
        combine="mean",
        scales=SCALES,
        colour_cells=args.colour_cells,
        seed=SEED,
    )
    examples: dict[str, ExampleSet] = {}
    data_record: dict[str, Any] = {}
    models: dict[str, DetectorModel] = {}
    for n in sizes:
        ex, data_record[str(n)] = training_examples(n, work, catalogue, train_bg, cfg)
        examples[str(n)] = ExampleSet.concat([ex, real_others])
        models[str(n)] = train_detector(
            examples[str(n)], negatives, catalogue, feature_net, feature_info, train_config
        )
        log.info("trained round 0 for %d examples per class", n)

    mined = mine_negatives(models, train_bg, args.mine_frames, detect_cfg, SEED) if args.mine_frames else {}
    unmined = models[str(sizes[0])]
    for name in list(mined):
        models[name] = train_detector(
            examples[name],
            ExampleSet.concat([negatives, mined[name]]),
            catalogue,
            feature_net,
            feature_info,
            train_config,
        )
        data_record[name]["mined_negatives"] = len(mined[name])
    if mined:
        models[f"{sizes[0]}-unmined"] = unmined

    for name, model in models.items():
        save_model(model, work / "models" / name)
    val = eval_scenes(val_bg, catalogue, cfg, SEED + 1, work / "val")
    images = {"val": val}
    found_val = detect_all(models, val, detect_cfg)
    results = evaluate(found_val, None, None, images, codes)
    provenance = {
        "command": command,
        "git_revision": git_revision(),
        "data": "../shared: data/signs/DE-png, data/gtsdb, data/gtsrb (Train, class 17)",
    }
    variant = ""
    if args.ship is not None:
        # Ship as soon as the thresholds are known; written again below with the test scores.
        name = str(args.ship)
        variant = max(VARIANTS, key=lambda v: results[name][v]["validation"]["map"])
        provenance.update(examples_per_class=args.ship, training_data=data_record[name])
        ship(models[name], results[name][variant], variant, provenance)
        log.info("shipped %s/%s", name, variant)

    test = eval_scenes(test_bg, catalogue, cfg, SEED + 2, work / "test")
    real = real_267_images()[: args.real_frames]
    images.update(test=test, real=real)
    results = evaluate(
        found_val, detect_all(models, test, detect_cfg), detect_all(models, real, GTSDB_DETECT), images, codes
    )
    report = {
        "command": command,
        "git_revision": provenance["git_revision"],
        "seconds": round(time.time() - started),
        "shared_data": provenance["data"],
        "feature_net": feature_info.metadata.get("command", str(args.features or "shipped")),
        "classes": codes,
        "left_out": "the paper's class 9001 is not an identifiable sign code and is not in the catalogue",
        "frames": {
            "train_backgrounds": (
                f"GTSDB {TRAIN_FRAMES.start}-{TRAIN_FRAMES.stop - 1} without GTSRB-17, {len(train_bg)} frames"
            ),
            "validation": f"{len(val)} scenes on GTSDB {VAL_FRAMES.start}-{VAL_FRAMES.stop - 1}",
            "test": f"{len(test)} scenes on GTSDB {TEST_FRAMES.start}-{TEST_FRAMES.stop - 1}",
            "real_267": f"{len(real)} GTSDB frames with GTSRB-17, {sum(len(r.truth) for r in real)} boxes",
        },
        "negatives": {"background_patches": len(negatives), "real_other_signs": len(real_others)},
        "training_data": data_record,
        "train_config": {
            "n_trees": args.trees,
            "class_weight": "balanced_subsample",
            "head": "logistic, balanced",
            "colour_cells": args.colour_cells,
        },
        "results": results,
    }
    if args.ship is not None:
        ship(models[str(args.ship)], results[str(args.ship)][variant], variant, provenance)
        report["shipped"] = {
            "examples_per_class": args.ship,
            "variant": variant,
            "path": str(SHIP_DIR.relative_to(REPO)),
        }
    report = finite(report)
    (HERE / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    (HERE / "report.md").write_text(markdown(report), encoding="utf-8")
    log.info("done in %.0f s", time.time() - started)
    return 0


def finite(value: Any) -> Any:
    """The report with NaN / inf (no detection, a class never found) as null, so it stays strict JSON."""
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def fmt(value: Any, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def markdown(report: dict[str, Any]) -> str:
    """The report as a page: the method in brief, a row per (examples per class, head), the shipped model."""
    frames = report["frames"]
    lines = [
        "# Default detector: the paper's cyclist signs from few examples",
        "",
        f"Command: `{report['command']}` (revision {report['git_revision'][:10]}, {report['seconds']} s",
        "on the team's shared 2-core CPU). Reads `../shared` beside the repository: "
        f"{report['shared_data']}.",
        "",
        f"Classes: {', '.join(report['classes'])}. The paper's tenth class, 9001, is left out: it is not",
        "an identifiable sign code.",
        "",
        "Examples per class: rendered by `geosigns.train.synth` from two drawings per class (the",
        "official drawing and the project's own `geosigns.simulate.drawings`, alternating) onto GTSDB",
        "training frames; for DE:267 half of them are real GTSRB class-17 crops, one per physical sign.",
        "Each rendered image is one example (its perspective, light, blur, occlusion, pole, companion",
        "plate and JPEG artefacts are the augmentation of the drawing). Negatives: "
        f"{report['negatives']['background_patches']} random background patches (the paper's 2,000), "
        f"{report['negatives']['real_other_signs']} real GTSDB signs of other classes as `other`,",
        "rendered non-target signs as `other`, and (with --mine-frames > 0) one round of hard negatives",
        "mined from training frames.",
        "",
        f"Frames: training {frames['train_backgrounds']}; validation {frames['validation']}",
        f"(thresholds t_c by best F1 per class, choice of head); test {frames['test']}; real photos:",
        f"{frames['real_267']} (none of these frames is used for training). Scenes are 680×400 parts of",
        "GTSDB frames with 2–4 rendered signs; AP at IoU > 0.5; P / R / FP per image at the validation",
        "thresholds.",
        "",
        f"Heads: `forest` = the paper's random forest ({report['train_config']['n_trees']} trees, "
        "class-balanced), `head` = a class-balanced",
        "logistic regression on the same features (one 1×1 conv), `mean` = their average, "
        "`geomean` = their geometric mean (a window must score for both). Features: relu3"
        + (
            " + the 48 colour-layout cells (geosigns/detect/colour.py)."
            if report["train_config"].get("colour_cells")
            else " only."
        ),
        "",
        "| examples/class | head | val mAP | test mAP | test P | test R | test FP/img | real 267 AP "
        "| real 267 P | real 267 R | real FP (all classes) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, by_variant in report["results"].items():
        for variant, r in by_variant.items():
            real = r["real_gtsdb_267"]
            real_267 = real["per_class"].get("DE:267", {})
            lines.append(
                f"| {name} | {variant} | {fmt(r['validation']['map'])} | {fmt(r['test']['map'])} | "
                f"{fmt(r['test']['precision'])} | {fmt(r['test']['recall'])} | "
                f"{fmt(r['test']['false_positives_per_image'], 2)} | {fmt(real_267.get('ap'))} | "
                f"{fmt(real_267.get('precision'))} | {fmt(real_267.get('recall'))} | "
                f"{real['false_positives_all_classes']} |"
            )
    shipped = report.get("shipped")
    if shipped:
        chosen = report["results"][str(shipped["examples_per_class"])][shipped["variant"]]
        lines += [
            "",
            f"## Shipped: {shipped['examples_per_class']} examples per class, head `{shipped['variant']}`",
            "",
            f"`{shipped['path']}` — chosen by validation mAP. Test set per class:",
            "",
            "| class | t_c | test AP | test P | test R | test boxes |",
            "|---|---|---|---|---|---|",
        ]
        for code, v in chosen["test"]["per_class"].items():
            lines.append(
                f"| {code} | {fmt(chosen['thresholds'].get(code))} | {fmt(v['ap'])} | "
                f"{fmt(v['precision'])} | {fmt(v['recall'])} | {v['n_truth']} |"
            )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
