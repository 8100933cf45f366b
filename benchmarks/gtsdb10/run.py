"""GTSDB-10 few-shot detection benchmark (issue 4, paper §VI-B–D), on real street images.

Reads ``../shared`` beside the repository (GTSRB and GTSDB) and the feature network trained without the ten
target classes (``benchmarks/features/features-gtsrb33.safetensors``). Budget: exactly 15 GTSRB training
crops per target class, one frame from each of 15 different tracks (seeded), and no other example of
those classes. Negatives: 2,000 random background patches from the negative pool (GTSDB images without a
target sign), plus, for the improved variants, the 33 non-target GTSRB classes as an "other sign" class
and windows mined from the mining images (also target-free, also in the pool).

Images 0–599 are split once (seed 0): pool (target-free; negatives and mining), validation (thresholds
t_c and the choice of the default variant) and test (AP). Nothing of the pool or validation is scored.

    python benchmarks/gtsdb10/run.py [--max-test N] [--jobs 2]
    python benchmarks/gtsdb10/run.py --tune [--only N,...]

writes results.json / results.md / pr.png and the default model to benchmarks/gtsdb10/model/.
Feature maps (float32) of pool and validation images are cached under --cache, which is tied to one feature
network, so variants can be re-run. ``--tune`` compares the training recipes of ``RECIPES`` on the
validation images alone (the test images stay unseen) and writes tune.json / tune.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from geosigns.evaluate.detection import boxes_from_json, boxes_to_json
from geosigns.provenance import git_revision

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SHARED = REPO / ".." / "shared"
GTSRB = SHARED / "data" / "gtsrb"
GTSDB = SHARED / "data" / "gtsdb"
FEATURES = REPO / "benchmarks" / "features" / "features-gtsrb33.safetensors"

TARGETS = (1, 2, 11, 12, 13, 14, 17, 18, 25, 38)
SEED = 0
N_SHOTS = 15
N_BACKGROUND = 2000
N_POOL = 100  # target-free images reserved for negatives
N_VAL = 100
OTHER_PER_CLASS = 30
AUGMENT_COPIES = 10
PAPER_TREES = 50  # the paper variant keeps session 1's forest size whatever the recipe says
T_C_BETA = 2.0
"""t_c by best F-beta on validation (recall weighs twice; the paper variant keeps best F1): the boxes feed
fusion, which maps a sign seen once only at a high score, so a missed sign costs more than a false box.
Best F1 left the final boxes' mAP at 0.70 over five splits (thresholds.md; an outside run: 0.754 against
0.851 ranked). Session 23; before: best F1."""
ALL_SCALES = [1.0 / 1.3**k for k in range(8)]  # the paper's pyramid: boxes down to 18 px (0.5 % are smaller)

log = logging.getLogger("gtsdb10")


@dataclass(frozen=True)
class Recipe:
    """How the improved variants are trained; the defaults are the committed run's (see tune.py/tune.md)."""

    n_mine: int = 100
    """Pool images scanned for hard negatives (at most N_POOL)."""
    mine_rounds: int = 2
    mine_per_image: int = 100
    local_max: bool = True
    """Mine only windows that are the best of their 3×3 neighbourhood (more distinct negatives per image)."""
    n_trees: int = 50
    head_c: float = 1.0
    """Inverse L2 strength of the logistic head (smaller: softer, less confident probabilities)."""
    colour: bool = True
    """Append the colour-layout features (geosigns.detect.colour) to relu3 (not in the paper variant)."""


# ---- data ---------------------------------------------------------------------------------------------


def read_gtsdb() -> pd.DataFrame:
    gt = pd.read_csv(GTSDB / "gt.txt", sep=";", header=None, names=["file", "x1", "y1", "x2", "y2", "c"])
    gt["image"] = gt["file"].str[:5].astype(int)
    return gt


def split_images(gt: pd.DataFrame, n_mine: int, seed: int = SEED) -> dict[str, list[int]]:
    rng = np.random.default_rng(seed)
    with_target = set(gt.loc[gt["c"].isin(TARGETS), "image"])
    free = np.array(sorted(set(range(600)) - with_target))
    rng.shuffle(free)
    pool = sorted(free[:N_POOL].tolist())
    rest = np.array(sorted(set(range(600)) - set(pool)))
    rng.shuffle(rest)
    return {
        "pool": pool,
        "mine": sorted(free[: min(n_mine, N_POOL)].tolist()),
        "val": sorted(rest[:N_VAL].tolist()),
        "test_order": rest[N_VAL:].tolist(),  # seeded order: --max-test takes a prefix
    }


def image_path(n: int) -> Path:
    return GTSDB / f"{n:05d}.jpg"


def truth_boxes(gt: pd.DataFrame, n: int) -> Any:
    from geosigns.detect.boxes import Boxes

    rows = gt[(gt["image"] == n) & gt["c"].isin(TARGETS)]
    # gt.txt is 1-px inclusive: the right/bottom pixel edge is x2 + 1
    xyxy = rows[["x1", "y1", "x2", "y2"]].to_numpy(float) + np.array([0, 0, 1, 1])
    return Boxes(xyxy, np.ones(len(rows)), rows["c"].astype(str).to_numpy(object))


def all_boxes(gt: pd.DataFrame, n: int) -> np.ndarray:
    rows = gt[gt["image"] == n]
    return rows[["x1", "y1", "x2", "y2"]].to_numpy(float) + np.array([0, 0, 1, 1])


def few_shot_crops(index: pd.DataFrame, rng: np.random.Generator) -> tuple[pd.DataFrame, pd.DataFrame]:
    """15 target crops per class (one frame of each of 15 tracks) and the non-target 'other' crops."""
    stems = index["path"].map(lambda p: Path(p).stem.split("_"))
    index = index.assign(track=stems.map(lambda s: int(s[1])))
    chosen, other = [], []
    for cid, rows in index.groupby("class_id"):
        tracks = sorted(rows["track"].unique())
        n = N_SHOTS if cid in TARGETS else min(OTHER_PER_CLASS, len(tracks))
        picked = rng.choice(tracks, size=n, replace=False)
        for track in sorted(picked):
            frames = rows[rows["track"] == track]
            row = frames.iloc[int(rng.integers(len(frames)))]
            (chosen if cid in TARGETS else other).append(row)
    return pd.DataFrame(chosen), pd.DataFrame(other)


def crops_of(rows: pd.DataFrame) -> np.ndarray:
    from geosigns.detect.features import PATCH_PX, SIGN_FRACTION
    from geosigns.images import read_image
    from geosigns.train.gtsrb import crop_sign

    return np.stack(
        [
            crop_sign(read_image(Path(r.path)), (r.x1, r.y1, r.x2, r.y2), PATCH_PX, SIGN_FRACTION)
            for r in rows.itertuples()
        ]
    )


# ---- feature-map cache ----------------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _init_worker(features_path: str) -> None:
    torch.set_num_threads(1)
    from geosigns.detect.fcn import FcnFeatures
    from geosigns.detect.features import load_feature_net

    net, _ = load_feature_net(Path(features_path))
    _WORKER["features"] = FcnFeatures(net)


def _extract(job: tuple[int, str]) -> int:
    from geosigns.detect.fcn import feature_maps
    from geosigns.images import read_image

    n, out = job
    maps = feature_maps(_WORKER["features"], read_image(image_path(n)), ALL_SCALES)
    arrays = {f"f{k}": m.values for k, m in enumerate(maps)}  # float32: scoring from cache = from image
    arrays["sx"] = np.array([m.scale_x for m in maps])
    arrays["sy"] = np.array([m.scale_y for m in maps])
    tmp = Path(out).with_suffix(".part.npz")
    np.savez(tmp, **arrays)
    tmp.replace(out)
    return n


def check_cache(cache: Path, features_path: Path) -> None:
    """Tie the cache folder to one feature network: maps of another network would be silently wrong."""
    import hashlib

    digest = hashlib.sha256(features_path.read_bytes()).hexdigest()
    stamp = cache / "features.sha256"
    cache.mkdir(parents=True, exist_ok=True)
    if stamp.exists() and stamp.read_text().strip() != digest:
        raise SystemExit(f"error: {cache} holds feature maps of another feature network; pass a new --cache")
    stamp.write_text(digest + "\n")


def start_caching(images: list[int], cache: Path, features_path: Path, jobs: int) -> list[Any]:
    """Extract missing feature maps in worker processes; returns the futures to wait on."""
    todo = [(n, str(cache / f"{n:05d}.npz")) for n in images if not (cache / f"{n:05d}.npz").exists()]
    if not todo:
        return []
    log.info("extracting feature maps of %d images with %d workers", len(todo), jobs)
    pool = ProcessPoolExecutor(jobs, initializer=_init_worker, initargs=(str(features_path),))
    futures = [pool.submit(_extract, job) for job in todo]
    pool.shutdown(wait=False)
    return futures


def load_maps(cache: Path, n: int, colour: bool = False) -> list[Any]:
    """Cached relu3 maps of one image; with ``colour`` the colour-layout maps (cheap, computed from the
    image at the same scales) are appended, giving what FcnFeatures(colour=True) computes."""
    from geosigns.detect.fcn import ScaleMap

    with np.load(cache / f"{n:05d}.npz") as data:
        maps = [
            ScaleMap(data[f"f{k}"], float(data["sx"][k]), float(data["sy"][k]))
            for k in range(len(data["sx"]))
        ]
    if not colour:
        return maps
    from geosigns.detect.colour import ColourCells
    from geosigns.detect.fcn import resize_image
    from geosigns.detect.features import preprocess
    from geosigns.images import read_image

    image = read_image(image_path(n))
    cells = ColourCells()
    out = []
    for m, scale in zip(maps, ALL_SCALES, strict=True):
        with torch.no_grad():
            extra = cells(preprocess(resize_image(image, scale)[None]))[0].numpy()
        if extra.shape[1:] != m.values.shape[1:]:
            raise RuntimeError(f"colour maps of image {n} do not match its cached maps: pass a new --cache")
        out.append(ScaleMap(np.concatenate([m.values, extra]), m.scale_x, m.scale_y))
    return out


# ---- variants -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Variant:
    name: str
    combine: str
    class_weight: str | None
    other: bool
    augment: bool
    mine: bool
    first_scale_index: int  # index into ALL_SCALES of the pyramid's first scale (0: the paper's s0 = 1)
    description: str


VARIANTS = (
    Variant(
        "paper",
        "forest",
        None,
        False,
        False,
        False,
        0,
        "paper: forest, 15 crops/class + 2,000 background patches, scales 1 … 1/1.3^7",
    ),
    Variant(
        "forest+",
        "forest",
        "balanced_subsample",
        True,
        True,
        True,
        0,
        "balanced forest, other-sign class, 10 jittered views per crop, 2 rounds of mining",
    ),
    Variant(
        "head+",
        "head",
        None,
        True,
        True,
        True,
        0,
        "class-weighted logistic head (1×1 conv), same data and mining as forest+",
    ),
    Variant(
        "mean+",
        "mean",
        "balanced_subsample",
        True,
        True,
        False,
        0,
        "mean of the forest+ and head+ probabilities (the two models side by side, no retraining)",
    ),
    Variant(
        "geomean+",
        "geomean",
        "balanced_subsample",
        True,
        True,
        False,
        0,
        "geometric mean √(forest+ · head+): a window must score for both (no retraining)",
    ),
)


def model_maps(model: Any, maps: list[Any], first: int) -> list[Any]:
    from geosigns.detect.fcn import ScaleMap

    out = []
    with torch.no_grad():
        for m in maps[first : first + 8]:
            # maps may carry colour channels after relu3 that this model does not read
            values = torch.from_numpy(np.ascontiguousarray(m.values[: model.feature_dim]))
            probs = model.net.classify_features(values).numpy()
            out.append(ScaleMap(probs, m.scale_x, m.scale_y))
    return out


def mine(
    model: Any, gt: pd.DataFrame, images: list[int], cache: Path, first: int, recipe: Recipe
) -> tuple[np.ndarray, list]:
    """Feature vectors of the windows scoring highest for a target class in target-free images."""
    from scipy.ndimage import maximum_filter

    from geosigns.detect.boxes import iou_matrix
    from geosigns.detect.features import PATCH_PX, SIGN_FRACTION, STRIDE_PX

    feats, labels = [], []
    sign_cols = list(model.sign_columns)
    for n in images:
        maps = load_maps(cache, n, recipe.colour)[first : first + 8]
        probs = model_maps(model, maps, 0)
        scored = []
        for k, p in enumerate(probs):
            best = p.values[sign_cols].max(axis=0)
            keep = best >= 0.1
            if recipe.local_max:
                keep &= best >= maximum_filter(best, size=3, mode="nearest")
            rows, cols = np.nonzero(keep)
            scored += [(best[r, c], k, r, c) for r, c in zip(rows, cols, strict=True)]
        scored.sort(reverse=True)
        boxes = all_boxes(gt, n)
        for _, k, r, c in scored[: recipe.mine_per_image]:
            m = maps[k]
            side = PATCH_PX / m.scale_x
            cx, cy = (c * STRIDE_PX) / m.scale_x + side / 2, (r * STRIDE_PX) / m.scale_y + side / 2
            half = SIGN_FRACTION * side / 2
            box = np.array([[cx - half, cy - half, cx + half, cy + half]])
            is_sign = len(boxes) and iou_matrix(box, boxes).max() > 0.3
            feats.append(m.values[: model.feature_dim, r, c])
            labels.append("other" if is_sign else "background")
    return (np.stack(feats) if feats else np.zeros((0, model.feature_dim), np.float32)), labels


def _init_scorer(staging: str, names: list[str], firsts: list[int], cache: str) -> None:
    torch.set_num_threads(1)
    from geosigns.detect.fcn import FcnFeatures
    from geosigns.detect.model import load_model

    _WORKER["models"] = [(load_model(Path(staging) / n), k) for n, k in zip(names, firsts, strict=True)]
    _WORKER["names"] = names
    colour = any(model.colour_cells for model, _ in _WORKER["models"])  # the superset of every model's input
    _WORKER["features"] = FcnFeatures(_WORKER["models"][0][0].feature_net, colour)
    _WORKER["cache"] = Path(cache)


def _score(n: int) -> list[Any]:
    from geosigns.detect.boxes import candidates, select_boxes
    from geosigns.detect.fcn import ScaleMap, combine_probabilities, feature_maps
    from geosigns.images import read_image

    if (_WORKER["cache"] / f"{n:05d}.npz").exists():  # the same maps, stored by start_caching
        maps = load_maps(_WORKER["cache"], n, _WORKER["features"].colour is not None)
    else:
        maps = feature_maps(_WORKER["features"], read_image(image_path(n)), ALL_SCALES)
    probs: dict[str, list[Any]] = {}
    out = []
    for (model, first), name in zip(_WORKER["models"], _WORKER["names"], strict=True):
        if model.combine in ("mean", "geomean") and "forest+" in probs and "head+" in probs:
            # combined from the two maps already computed: the same numbers as model.net, half the work
            probs[name] = [
                ScaleMap(
                    combine_probabilities(
                        torch.from_numpy(a.values), torch.from_numpy(b.values), model.combine
                    ).numpy(),
                    a.scale_x,
                    a.scale_y,
                )
                for a, b in zip(probs["forest+"], probs["head+"], strict=True)
            ]
        else:
            probs[name] = model_maps(model, maps, first)
        cand = candidates(probs[name], model.sign_columns, 0.2)
        out.append(select_boxes(cand, {}, model.class_nms_iou, 0.5, None))
    return out


def score_images(
    images: list[int],
    staging: Path,
    variants: list[Variant],
    jobs: int,
    started: float,
    partial: Path | None,
    cache: Path,
) -> dict[str, list]:
    names = [v.name for v in variants]
    out: dict[str, list] = {name: [] for name in names}
    init = (str(staging), names, [v.first_scale_index for v in variants], str(cache))
    with ProcessPoolExecutor(jobs, initializer=_init_scorer, initargs=init) as pool:
        for i, boxes in enumerate(pool.map(_score, images), start=1):
            for name, b in zip(names, boxes, strict=True):
                out[name].append(b)
            if i % 4 == 0:
                log.info("scored %d/%d images (%.0f s so far)", i, len(images), time.time() - started)
            if i % 4 == 0 and partial is not None:
                partial.write_text(json.dumps({k: [boxes_to_json(b) for b in v] for k, v in out.items()}))
    return out


# ---- main ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Setup:
    """What every variant is trained and scored from: data, split, examples and the feature network."""

    gt: pd.DataFrame
    split: dict[str, list[int]]
    catalogue: Any
    feature_net: Any
    feature_info: Any
    x: dict[str, np.ndarray]  # feature vectors: shot, other, bg, aug
    shot_labels: np.ndarray
    provenance: dict[str, Any]
    seed: int  # of the split, the few-shot crops, the jitter and the forests


def add_options(parser: argparse.ArgumentParser) -> None:
    """The data options (also of --tune)."""
    parser.add_argument("--features", type=Path, default=FEATURES)
    parser.add_argument(
        "--cache", type=Path, default=Path("/tmp/gtsdb10-cache"), help="feature maps of pool/val images"
    )
    parser.add_argument("--jobs", type=int, default=2)


def add_recipe_options(parser: argparse.ArgumentParser) -> None:
    default = Recipe()
    parser.add_argument("--mine-images", type=int, default=default.n_mine)
    parser.add_argument("--mine-rounds", type=int, default=default.mine_rounds)
    parser.add_argument("--mine-per-image", type=int, default=default.mine_per_image)
    parser.add_argument("--local-max", action=argparse.BooleanOptionalAction, default=default.local_max)
    parser.add_argument("--trees", type=int, default=default.n_trees)
    parser.add_argument("--head-c", type=float, default=default.head_c)
    parser.add_argument("--colour", action=argparse.BooleanOptionalAction, default=default.colour)


def recipe_from(args: argparse.Namespace) -> Recipe:
    return Recipe(
        n_mine=args.mine_images,
        mine_rounds=args.mine_rounds,
        mine_per_image=args.mine_per_image,
        local_max=args.local_max,
        n_trees=args.trees,
        head_c=args.head_c,
        colour=args.colour,
    )


def missing_data(features: Path) -> str | None:
    for needed in (GTSRB / "Train.csv", GTSDB / "gt.txt"):
        if not needed.exists():
            return f"skip: {needed} not found (this benchmark needs ../shared beside the repository)"
    if not features.exists():
        return f"skip: feature network {features} not found (train it: see benchmarks/features)"
    return None


def prepare(
    features: Path, cache: Path, recipe: Recipe, jobs: int, cache_images: list[str], seed: int = SEED
) -> Setup:
    """Split, few-shot crops, background patches and their features; feature maps of the named split parts
    cached (the mining images always)."""
    from geosigns.catalogue import load_catalogue
    from geosigns.detect.features import load_feature_net
    from geosigns.train.detector import patch_features
    from geosigns.train.examples import augment, sample_background
    from geosigns.train.gtsrb import read_index

    catalogue = load_catalogue(HERE / "catalogue.toml")
    gt = read_gtsdb()
    split = split_images(gt, recipe.n_mine, seed)
    rng = np.random.default_rng(seed)
    shots, others = few_shot_crops(read_index(GTSRB, "train"), rng)
    feature_net, feature_info = load_feature_net(features)
    unseen = set(TARGETS) & set(feature_info.class_ids)
    if unseen:
        raise SystemExit(f"error: the feature network was trained on target classes {sorted(unseen)}")
    check_cache(cache, features)
    to_cache = sorted({n for part in ["mine", *cache_images] for n in split[part]})
    caching = start_caching(to_cache, cache, features, min(jobs, len(to_cache)))
    suffix = ("-colour" if recipe.colour else "") + (f"-seed{seed}" if seed != SEED else "")
    example_cache = cache / f"examples{suffix}.npz"  # feature maps of images do not depend on the seed
    if example_cache.exists():
        with np.load(example_cache, allow_pickle=False) as data:
            x = {k: data[k] for k in ("shot", "other", "bg", "aug")}
            shot_labels = data["shot_labels"].astype(object)
    else:
        shot_patches = crops_of(shots)
        shot_labels = shots["class_id"].astype(str).to_numpy(object)
        background = sample_background(
            [image_path(n) for n in split["pool"]],
            N_BACKGROUND,
            rng,
            {image_path(n): all_boxes(gt, n) for n in split["pool"]},
        )
        aug_patches = augment(shot_patches, AUGMENT_COPIES, np.random.default_rng(seed + 1))
        x = {
            "shot": patch_features(feature_net, shot_patches, recipe.colour),
            "other": patch_features(feature_net, crops_of(others), recipe.colour),
            "bg": patch_features(feature_net, background.patches, recipe.colour),
            "aug": patch_features(feature_net, aug_patches, recipe.colour),
        }
        np.savez(example_cache, **x, shot_labels=shot_labels.astype(str))
    log.info("examples: %s", {k: len(v) for k, v in x.items()})
    for future in caching:
        future.result()
    provenance = {
        "command": "python benchmarks/gtsdb10/" + Path(sys.argv[0]).name + " " + " ".join(sys.argv[1:]),
        "data": "GTSRB Train (15 crops per GTSDB-10 class, 30 per other class) + GTSDB 00000-00599",
        "git_revision": git_revision(),
        "feature_net": str(features.relative_to(REPO) if features.is_relative_to(REPO) else features),
        "training_crops": sorted(shots["path"].map(lambda p: Path(p).name)),
        "split_seed": seed,
        "recipe": asdict(recipe),
    }
    return Setup(gt, split, catalogue, feature_net, feature_info, x, shot_labels, provenance, seed)


def train_variants(setup: Setup, recipe: Recipe, wanted: list[Variant], cache: Path) -> dict[str, Any]:
    """Each wanted variant's model (mean/geomean reuse the forest+ and head+ models)."""
    from geosigns.detect.fcn import feature_dim
    from geosigns.detect.forest import ForestConfig
    from geosigns.detect.model import ScaleConfig
    from geosigns.train.detector import TrainConfig, fit_detector

    x = setup.x
    aug_labels = np.repeat(setup.shot_labels, AUGMENT_COPIES)
    models: dict[str, Any] = {}
    for v in wanted:
        if v.combine in ("mean", "geomean"):
            forest_model, head_model = models["forest+"], models["head+"]
            models[v.name] = replace(forest_model, head=head_model.head, combine=v.combine)
            continue
        xs_ = [x["shot"], x["bg"]] + ([x["aug"]] if v.augment else []) + ([x["other"]] if v.other else [])
        ys_ = [setup.shot_labels, np.array(["background"] * len(x["bg"]), object)]
        ys_ += [aug_labels] if v.augment else []
        ys_ += [np.array(["other"] * len(x["other"]), object)] if v.other else []
        improved = v.name != "paper"
        config = TrainConfig(
            forest=ForestConfig(
                n_trees=recipe.n_trees if improved else PAPER_TREES,
                class_weight=v.class_weight,
                seed=setup.seed,
            ),
            combine=v.combine,
            head_c=recipe.head_c,
            colour_cells=recipe.colour and improved,
            scales=ScaleConfig(first_scale=ALL_SCALES[v.first_scale_index], n_scales=8, factor=1.3),
            seed=setup.seed,
        )
        xs, ys = np.concatenate(xs_), np.concatenate(ys_).astype(str)
        xs = xs[:, : feature_dim(config.colour_cells)]  # the paper's variant reads relu3 only
        fit = (setup.catalogue, setup.feature_net, setup.feature_info, config, dict(setup.provenance))
        model = fit_detector(xs, ys, *fit)
        for round_ in range(recipe.mine_rounds if v.mine else 0):
            x_new, y_new = mine(model, setup.gt, setup.split["mine"], cache, v.first_scale_index, recipe)
            log.info(
                "%s: mining round %d added %d windows (%d on non-target signs)",
                v.name,
                round_ + 1,
                len(y_new),
                sum(1 for s in y_new if s == "other"),
            )
            xs, ys = np.concatenate([xs, x_new]), np.concatenate([ys, np.array(y_new, str)])
            model = fit_detector(xs, ys, *fit)
        models[v.name] = model
    return models


def tune_thresholds(
    models: dict[str, Any], wanted: list[Variant], val_boxes: dict[str, list], val_truth: list
) -> dict[str, Any]:
    """Per-class t_c on validation images, by the library's rule (best F-beta per class, T_C_BETA, shrunk
    toward the pooled cut, SHRINK_BOXES; the paper variant: the paper's best F1 per class); returns
    {variant: {val_mAP, val_AP, thresholds}} and stores the thresholds in ``models``."""
    from geosigns.train.thresholds import SHRINK_BOXES, tune_on_detections

    out: dict[str, Any] = {}
    for v in wanted:
        # the library's rule: a class never found on the validation images (or absent there) would get
        # t_c = inf and never be reported; it falls back to the median of the tuned thresholds
        paper = v.name == "paper"
        tuned = tune_on_detections(
            val_boxes[v.name],
            val_truth,
            [str(c) for c in TARGETS],
            shrink_boxes=0.0 if paper else SHRINK_BOXES,
            beta=1.0 if paper else T_C_BETA,
        )
        models[v.name] = replace(models[v.name], thresholds=dict(tuned.values))
        out[v.name] = {
            "description": v.description,
            "val_mAP": tuned.mean_ap,
            "val_AP": tuned.ap,
            "thresholds": dict(tuned.values),
        }
    return out


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_options(parser)
    add_recipe_options(parser)
    parser.add_argument("--max-test", type=int, default=None, help="score only the first N test images")
    parser.add_argument("--variants", default=",".join(v.name for v in VARIANTS))
    parser.add_argument("--out", type=Path, default=HERE)
    parser.add_argument("--reuse-boxes", action="store_true", help="reuse the scored boxes of a previous run")
    parser.add_argument(
        "--seed", type=int, default=SEED, help="another split, other few-shot crops (a check of the spread)"
    )
    parser.add_argument(
        "--save-models",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="write model/, model-paper/",
    )
    parser.add_argument(
        "--tune", action="store_true", help="compare RECIPES on the validation images (tune.json / tune.md)"
    )
    parser.add_argument("--only", default=None, help="with --tune: comma-separated indices into RECIPES")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    skip = missing_data(args.features)
    if skip:
        print(skip)
        return 0
    torch.set_num_threads(2)
    if args.tune:
        return tune(args)
    from geosigns.detect.model import save_model
    from geosigns.evaluate.detection import average_precision, precision_recall, rank_class

    started = time.time()
    recipe = recipe_from(args)
    setup = prepare(args.features, args.cache, recipe, args.jobs, ["val"], args.seed)
    gt, split = setup.gt, setup.split
    codes = [str(c) for c in TARGETS]
    test = sorted(split["test_order"][: args.max_test] if args.max_test else split["test_order"])
    wanted = [v for v in VARIANTS if v.name in args.variants.split(",")]
    models = train_variants(setup, recipe, wanted, args.cache)
    log.info("trained %s (%.0f s so far)", list(models), time.time() - started)

    # every variant scored on the same feature maps, computed once per image in worker processes
    staging = args.cache / "models"
    for name, model in models.items():
        save_model(model, staging / name)
    val_truth = [truth_boxes(gt, n) for n in split["val"]]
    test_truth = [truth_boxes(gt, n) for n in test]
    boxes_file = args.cache / (
        f"boxes-{len(test)}" + (f"-seed{args.seed}" if args.seed != SEED else "") + ".json"
    )
    if args.reuse_boxes and boxes_file.exists():
        scored = {k: [boxes_from_json(b) for b in v] for k, v in json.loads(boxes_file.read_text()).items()}
    else:
        partial = boxes_file.with_suffix(".partial.json")
        scored = score_images(split["val"] + test, staging, wanted, args.jobs, started, partial, args.cache)
        boxes_file.write_text(json.dumps({k: [boxes_to_json(b) for b in v] for k, v in scored.items()}))
    val_boxes = {k: v[: len(split["val"])] for k, v in scored.items()}
    test_boxes = {k: v[len(split["val"]) :] for k, v in scored.items()}

    # thresholds t_c and the choice of the default from the validation images
    results: dict[str, Any] = {"variants": tune_thresholds(models, wanted, val_boxes, val_truth)}
    default = max(wanted, key=lambda v: results["variants"][v.name]["val_mAP"])
    log.info(
        "validation mAP: %s; default: %s",
        {k: round(r["val_mAP"], 3) for k, r in results["variants"].items()},
        default.name,
    )

    pr_curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for v in wanted:
        ap, prf = {}, {}
        pr_curves[v.name] = {}
        for code in codes:
            ranked = rank_class(test_boxes[v.name], test_truth, code)
            ap[code] = average_precision(ranked)
            precision, recall = precision_recall(ranked)
            pr_curves[v.name][code] = (precision, recall)
            t_c = models[v.name].thresholds[code]
            kept = ranked.scores >= t_c
            tp = int(ranked.true_positive[kept].sum())
            p = tp / max(int(kept.sum()), 1)
            r = tp / max(ranked.n_truth, 1)
            prf[code] = {
                "precision": p,
                "recall": r,
                "f1": 2 * p * r / (p + r) if p + r else 0.0,
                "n_truth": ranked.n_truth,
            }
        results["variants"][v.name].update(
            {"test_AP": ap, "test_mAP": float(np.nanmean(list(ap.values()))), "test_at_t_c": prf}
        )
    results.update(
        {
            "default": default.name,
            "split": {
                "pool_images": split["pool"],
                "mining_images": split["mine"],
                "validation_images": split["val"],
                "test_images": test,
                "n_test_boxes": int(sum(len(t) for t in test_truth)),
            },
            "provenance": setup.provenance,
            "runtime_s": time.time() - started,
        }
    )
    final = models[default.name]
    final = replace(
        final,
        provenance={
            **final.provenance,
            "metrics": {
                "test_mAP": results["variants"][default.name]["test_mAP"],
                "test_AP": results["variants"][default.name]["test_AP"],
                "test_images": len(test),
            },
            "variant": default.name,
        },
    )
    if args.save_models:
        save_model(final, args.out / "model")
        if "paper" in models:
            save_model(models["paper"], args.out / "model-paper")
    (args.out / "results.json").write_text(json.dumps(results, indent=2, default=float) + "\n")
    plot(pr_curves, results, args.out / "pr.png", codes)
    write_markdown(results, args.out / "results.md", codes)
    log.info("done in %.0f s", time.time() - started)
    return 0


# ---- --tune: training recipes on the validation images only ---------------------------------------------

SESSION3 = replace(Recipe(), colour=False)  # every pool image mined, local maxima only
BASE = replace(SESSION3, n_mine=40, local_max=False)  # session 2's recipe
RECIPES = (
    BASE,
    SESSION3,
    replace(SESSION3, mine_rounds=3),
    replace(SESSION3, n_trees=150),
    replace(SESSION3, head_c=0.1),
    Recipe(),  # session 4 = session 3 + colour-layout features
)
TUNE_VARIANTS = ("forest+", "head+", "mean+", "geomean+")
MIN_BOXES = 5
"""Classes with fewer validation boxes (11: 2, 14: 1, 18: 3) make the plain validation mAP jump by up to 0.1
on one box; recipes are compared on the mean AP of the classes with at least this many boxes."""


def tune(args: argparse.Namespace) -> int:
    """Each recipe trains forest+ and head+ as the benchmark does, derives mean+ and geomean+, and scores
    all four on the validation images from cached feature maps; tune.json / tune.md after every recipe."""
    from geosigns.detect.model import save_model

    wanted = [v for v in VARIANTS if v.name in TUNE_VARIANTS]
    chosen = [int(i) for i in args.only.split(",")] if args.only else range(len(RECIPES))
    out_json = HERE / "tune.json"
    for index in chosen:
        recipe = RECIPES[index]
        started = time.time()
        setup = prepare(args.features, args.cache, recipe, args.jobs, ["val", "pool"])
        models = train_variants(setup, recipe, wanted, args.cache)
        staging = args.cache / "tune-models"
        for name, model in models.items():
            save_model(model, staging / name)
        boxes = score_images(setup.split["val"], staging, wanted, args.jobs, started, None, args.cache)
        truth = [truth_boxes(setup.gt, n) for n in setup.split["val"]]
        scores = tune_thresholds(models, wanted, boxes, truth)
        counts = Counter(str(c) for t in truth for c in t.labels)
        stable = [c for c, k in counts.items() if k >= MIN_BOXES]
        row = {
            "recipe": asdict(recipe),
            "val_mAP": {k: round(v["val_mAP"], 4) for k, v in scores.items()},
            "val_mAP_stable": {
                k: round(sum(v["val_AP"][c] for c in stable) / len(stable), 4) for k, v in scores.items()
            },
            "stable_classes": sorted(stable, key=int),
            "val_AP": {k: {c: round(a, 3) for c, a in v["val_AP"].items()} for k, v in scores.items()},
            "features": setup.provenance["feature_net"],
            "git_revision": setup.provenance["git_revision"],
            "runtime_s": round(time.time() - started),
        }
        log.info("recipe %d %s: %s", index, asdict(recipe), row["val_mAP"])
        rows: list[dict[str, Any]] = json.loads(out_json.read_text())["runs"] if out_json.exists() else []
        rows = [r for r in rows if not (r["recipe"] == row["recipe"] and r["features"] == row["features"])]
        rows.append(row)
        out_json.write_text(json.dumps({"runs": rows}, indent=2) + "\n")
        write_tune_markdown(rows, HERE / "tune.md")
    return 0


def write_tune_markdown(rows: list[dict[str, Any]], path: Path) -> None:
    keys = list(asdict(BASE))
    lines = [
        "# GTSDB-10 recipe tuning on the 100 validation images (run.py --tune)",
        "",
        "Validation only; test images are not scored here. Each cell: mAP over the ten classes / mean AP",
        f"over the classes with at least {MIN_BOXES} validation boxes (the recipe is chosen on the second).",
        "",
        "| " + " | ".join(keys) + " | " + " | ".join(TUNE_VARIANTS) + " | features | time (s) |",
        "|" + "---|" * (len(keys) + len(TUNE_VARIANTS) + 2),
    ]
    for r in rows:
        values = " | ".join(str(r["recipe"][k]) for k in keys)
        stable = r.get("val_mAP_stable", {})
        nan = float("nan")
        maps = " | ".join(f"{r['val_mAP'].get(n, nan):.3f} / {stable.get(n, nan):.3f}" for n in TUNE_VARIANTS)
        lines.append(f"| {values} | {maps} | {Path(r['features']).name} | {r['runtime_s']} |")
    path.write_text("\n".join(lines) + "\n")


def plot(curves: dict, results: dict, path: Path, codes: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(curves)
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4.5), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        for code in codes:
            precision, recall = curves[name][code]
            ap = results["variants"][name]["test_AP"][code]
            ax.plot(
                np.concatenate([[0], recall]), np.concatenate([[1], precision]), label=f"{code} ({ap:.2f})"
            )
        ax.set_title(f"{name}: mAP {results['variants'][name]['test_mAP']:.3f}")
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.legend(fontsize=7, loc="lower left", title="class (AP)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def write_markdown(results: dict, path: Path, codes: list[str]) -> None:
    lines = [
        "# GTSDB-10 few-shot detection (benchmarks/gtsdb10/run.py)",
        "",
        f"Test: {len(results['split']['test_images'])} GTSDB images "
        f"({results['split']['n_test_boxes']} target "
        f"boxes), none used for training, negatives or thresholds. Default model: **{results['default']}** "
        "(best validation mAP). Split, few-shot crops and forests: seed "
        f"{results['provenance']['split_seed']}.",
        "",
        "| variant | " + " | ".join(codes) + " | mAP (test) | mAP (val) |",
        "|---|" + "---|" * (len(codes) + 2),
    ]
    for name, r in results["variants"].items():
        aps = " | ".join(f"{r['test_AP'][c]:.3f}" for c in codes)
        lines.append(f"| {name} | {aps} | **{r['test_mAP']:.3f}** | {r['val_mAP']:.3f} |")
    lines += ["", "Variants:", ""] + [
        f"- **{n}**: {r['description']}" for n, r in results["variants"].items()
    ]
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
