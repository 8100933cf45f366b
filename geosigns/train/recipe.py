"""The recipe that built the shipped detector, behind ``geosigns train forest``: one config, one function.

:func:`train_recipe` takes examples (signs, ``other`` signs, background patches) and, optionally, frames
with known boxes, and does what ``benchmarks/default_model/build.py`` used to do by hand:

1. fit the forest and the linear head on relu3 (+ colour cells) features (:mod:`geosigns.train.detector`);
2. ``mine_rounds`` rounds of hard-negative mining on the mining frames (:mod:`geosigns.train.mining`),
   refitting after each;
3. with ``gate`` set, train the window gate on the gate frames (:mod:`geosigns.train.gate`; a fifth of the
   frames held out to set its cut);
4. per combine variant (forest, head, mean, geomean; or the one asked for) the per-class thresholds t_c by
   F1 (:mod:`geosigns.train.thresholds`) on the validation frames, or, without them, on held-out
   examples; ``combine="auto"`` keeps the variant with the best validation mAP (ties: the first of
   forest, head, mean, geomean).

The model's provenance records all of it under ``recipe`` (config, data, mining counts, the gate, the mAP
of every variant, t_c with its F1 and source per class) next to ``command`` and ``git_revision``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geosigns.catalogue import Catalogue
from geosigns.config import DetectConfig
from geosigns.detect.detector import model_scales
from geosigns.detect.fcn import COMBINE_MODES, combine_probabilities
from geosigns.detect.features import FeatureNet, FeatureNetInfo
from geosigns.detect.gate import WindowGate
from geosigns.detect.model import DetectorModel
from geosigns.errors import DatasetError
from geosigns.evaluate.detection import score_detections, truth_boxes
from geosigns.evaluate.labelled import LabelledImage, detect_variants, read_labelled_csv
from geosigns.provenance import finite, git_revision
from geosigns.train.detector import (
    TrainConfig,
    TrainingData,
    fit_detector,
    load_training_data,
    patch_features,
    training_set,
)
from geosigns.train.examples import IMAGE_SUFFIXES, ExampleSet, boxes_by_image
from geosigns.train.gate import GateTrainConfig, gate_samples, train_gate
from geosigns.train.mining import mine_hard_negatives
from geosigns.train.thresholds import SHRINK_BOXES, holdout_split, tune_on_detections, tune_on_patches

log = logging.getLogger(__name__)

AUTO = "auto"
COMBINE_CHOICES = (AUTO, *COMBINE_MODES)


@dataclass(frozen=True)
class RecipeConfig:
    """How to train. ``train.combine`` is ignored: ``combine`` says which variant ships (``auto``: the
    best validation mAP; both forest and head are then fitted)."""

    train: TrainConfig = field(default_factory=TrainConfig)
    combine: str = AUTO
    mine_rounds: int = 1
    """Rounds of hard-negative mining (only with mining frames)."""
    mine_per_round: int = 1000
    """At most this many mined windows per round (the highest-scoring false boxes)."""
    holdout_fraction: float = 0.2
    """Without validation frames: the fraction of every label's examples held out to tune t_c."""
    shrink_boxes: float = SHRINK_BOXES
    """With validation frames: each class's best-F1 t_c is shrunk toward the pooled cut; a class with this
    many validation boxes weighs half (:func:`geosigns.train.thresholds.thresholds_from_ranked`)."""
    t_c_beta: float = 1.0
    """With validation frames: t_c by the best F-beta (1: F1, the paper's; 2: recall weighs twice)."""
    gate: GateTrainConfig | None = None
    """Train a window gate with this config (None: no gate)."""
    gate_held_out_fraction: float = 0.2
    detect: DetectConfig = field(default_factory=DetectConfig)
    """t_min and NMS for mining and validation (the detector's defaults)."""

    def __post_init__(self) -> None:
        if self.combine not in COMBINE_CHOICES:
            raise ValueError(f"combine must be one of {COMBINE_CHOICES}, not {self.combine!r}")
        if self.mine_rounds < 0 or self.mine_per_round < 0:
            raise ValueError("mine_rounds and mine_per_round must be >= 0")
        if not 0 < self.holdout_fraction < 1 or not 0 < self.gate_held_out_fraction < 1:
            raise ValueError("held-out fractions must lie in (0, 1)")
        if self.shrink_boxes < 0:
            raise ValueError(f"shrink_boxes must be >= 0, not {self.shrink_boxes}")
        if not self.t_c_beta > 0:
            raise ValueError(f"t_c_beta must be > 0, not {self.t_c_beta}")


@dataclass(frozen=True)
class RecipeData:
    """What the recipe learns from. ``examples``: signs (catalogue codes) and ``other`` signs;
    ``negatives``: background patches. Frames: ``validation`` (truth = the catalogue signs to score),
    ``mining`` and ``gate_frames`` (truth = every sign in the frame; none for a sign-free frame).
    ``record`` says where it all came from (stored in the model)."""

    examples: ExampleSet
    negatives: ExampleSet
    validation: Sequence[LabelledImage] = ()
    mining: Sequence[LabelledImage] = ()
    gate_frames: Sequence[LabelledImage] = ()
    record: dict[str, Any] = field(default_factory=dict)


def train_recipe(
    data: RecipeData,
    catalogue: Catalogue,
    feature_net: FeatureNet,
    feature_info: FeatureNetInfo,
    config: RecipeConfig = RecipeConfig(),
    provenance: dict[str, Any] | None = None,
) -> DetectorModel:
    """Train, mine, gate, tune t_c and choose the head (module docstring); returns the model to ship."""
    revision = git_revision()  # now: the code may change on disk while training runs
    if config.gate is not None and not data.gate_frames:
        raise DatasetError(
            "the window gate needs frames with their sign boxes (give full images with a box CSV)"
        )
    if data.validation and not any(len(im.truth) for im in data.validation):
        raise DatasetError(
            f"the {len(data.validation)} validation image(s) hold no box of the catalogue's classes; "
            "give validation boxes, or leave validation out to tune t_c on held-out examples"
        )
    auto = config.combine == AUTO
    train_config = replace(config.train, combine="mean" if auto else config.combine)
    train, origin = training_set(data.examples, data.negatives, catalogue, train_config)
    x = patch_features(feature_net, train.patches, train_config.colour_cells)
    y = train.labels.astype(str)

    def fit(xs: np.ndarray, ys: np.ndarray) -> DetectorModel:
        return fit_detector(xs, ys, catalogue, feature_net, feature_info, train_config)

    model = fit(x, y)
    mining: list[dict[str, int]] = []
    for round_ in range(config.mine_rounds if data.mining else 0):
        mined, n_false = mine_hard_negatives(model, data.mining, config.mine_per_round, config.detect)
        mining.append(
            {"round": round_ + 1, "frames": len(data.mining), "false_boxes": n_false, "added": len(mined)}
        )
        if not len(mined):
            break
        x = np.concatenate([x, patch_features(feature_net, mined.patches, train_config.colour_cells)])
        y = np.concatenate([y, mined.labels.astype(str)])
        origin = np.concatenate([origin, len(origin) + np.arange(len(mined))])
        model = fit(x, y)

    gate_record = None
    if config.gate is not None:
        gate = fit_gate(data.gate_frames, model_scales(model, config.detect), config)
        model = model.with_net(gate=gate)
        gate_record = gate.metadata

    codes = list(model.sign_columns.values())
    variants = list(COMBINE_MODES) if auto else [config.combine]
    default = config.train.default_threshold
    metrics: dict[str, Any] = {}
    if data.validation:
        tuned_on = "validation"
        truths = [im.truth for im in data.validation]
        found = detect_variants(model, data.validation, config.detect, variants)
        thresholds = {
            v: tune_on_detections(found[v], truths, codes, default, config.shrink_boxes, config.t_c_beta)
            for v in variants
        }
        for v in variants:
            metrics[v] = score_detections(found[v], truths, codes, thresholds[v].values)
        split_record: dict[str, Any] = {
            "images": len(truths),
            "boxes": int(sum(len(t) for t in truths)),
        }
    else:
        tuned_on = "held-out examples"
        # an example and its jittered views go out together; only the example itself is scored
        out = holdout_split(y, config.holdout_fraction, config.train.seed, groups=origin)
        held = out & (origin == np.arange(len(origin)))
        held_model = fit(x[~out], y[~out])
        probs = variant_probabilities(held_model, x[held], variants)
        thresholds = {
            v: tune_on_patches(probs[v], y[held], held_model.classes, codes, default) for v in variants
        }
        for v in variants:
            metrics[v] = {"map": round(thresholds[v].mean_ap, 4)}
        split_record = {
            "fraction": config.holdout_fraction,
            "held_out": {k: int(n) for k, n in zip(*np.unique(y[held], return_counts=True), strict=True)},
        }
    scores = {v: float(metrics[v]["map"]) for v in variants}
    chosen = max(variants, key=lambda v: scores[v] if np.isfinite(scores[v]) else -1.0)
    log.info("%s mAP per head %s: %s", tuned_on, {k: round(s, 4) for k, s in scores.items()}, chosen)
    thresholds[chosen].warn_fallbacks()
    # what ships, in every record: train.combine (ignored as asked) and the fitted parts' config say it too
    shipped_train = replace(train_config, combine=chosen)
    record = {
        "config": asdict(replace(config, train=shipped_train)),
        "data": data.record,
        "mining": mining,
        "gate": gate_record,
        "tuned_on": tuned_on,
        "split": split_record,
        "combine_map": scores,
        "combine": chosen,
        "thresholds": thresholds[chosen].record(),
    }
    final = model.with_net(
        combine=chosen,
        forest=None if chosen == "head" else model.forest,
        head=None if chosen == "forest" else model.head,
        thresholds=dict(thresholds[chosen].values),
        provenance=finite(
            {
                **model.provenance,
                "train_config": asdict(shipped_train),
                "git_revision": revision,
                **(provenance or {}),
                "train_counts": _counts(y),
                "recipe": record,
                "metrics": {tuned_on: metrics[chosen]},
            }
        ),
    )
    return final


def _counts(labels: np.ndarray) -> dict[str, int]:
    codes, counts = np.unique(labels, return_counts=True)
    return {str(c): int(n) for c, n in zip(codes, counts, strict=True)}


@torch.no_grad()
def variant_probabilities(
    model: DetectorModel, rows: np.ndarray, variants: Sequence[str]
) -> dict[str, np.ndarray]:
    """Class probabilities (N, C) of feature rows (N, D) for each combine variant of a forest+head model."""
    forest = head = None
    if model.forest is not None:
        net = model.net
        assert net.forest is not None
        forest = torch.from_numpy(net.forest.predict_rows(rows))
    if model.head is not None:
        logits = rows.astype(np.float32) @ model.head.weight.T + model.head.bias
        head = torch.softmax(torch.from_numpy(logits), dim=1)
    out = {}
    for v in variants:
        if v == "forest":
            assert forest is not None
            out[v] = forest.numpy()
        elif v == "head":
            assert head is not None
            out[v] = head.numpy()
        else:
            assert forest is not None and head is not None
            out[v] = combine_probabilities(forest, head, v).numpy()
    return out


def fit_gate(frames: Sequence[LabelledImage], scales: Sequence[float], config: RecipeConfig) -> WindowGate:
    """The window gate on frames with their sign boxes; a fraction of the frames sets its cut."""
    assert config.gate is not None
    if len(frames) < 2:
        raise DatasetError(
            f"the window gate needs at least 2 frames with sign boxes (got {len(frames)}); "
            "give full images with a box CSV, or train without the gate"
        )
    order = np.random.default_rng(config.gate.seed).permutation(len(frames))
    n_held = max(1, round(len(frames) * config.gate_held_out_fraction))
    parts = {"held": order[:n_held], "train": order[n_held:]}
    samples = {
        name: [s for i in index for s in gate_samples(frames[i].rgb(), frames[i].truth.xyxy, scales)]
        for name, index in parts.items()
    }
    try:
        gate = train_gate(samples["train"], samples["held"], config.gate)
    except ValueError as exc:
        raise DatasetError(f"window gate: {exc}") from exc
    metadata = {**gate.metadata, "frames": len(frames), "held_out_frames": n_held}
    log.info("gate threshold %.3f: %s", gate.threshold, metadata)
    return WindowGate(gate.net, gate.threshold, metadata)


# ---- geosigns train forest: the recipe from files --------------------------------------------------------


def recipe_data_from_files(data: TrainingData, catalogue: Catalogue, seed: int, gate: bool) -> RecipeData:
    """Examples, negatives and frames from the files of ``geosigns train forest``.

    Mining frames: ``data.mine_frames`` of the box CSV's images (every box listed there is kept clear)
    and the background folder's images, picked at random. Gate frames: the box CSV's images with their
    boxes. Validation: the validation CSV's images with their catalogue-class boxes."""
    examples, negatives = load_training_data(data, catalogue.codes, seed)
    boxed = boxes_by_image(data.box_csv, data.image_root) if data.box_csv is not None else {}
    frames = [LabelledImage(p.name, _boxes(b), path=p) for p, b in boxed.items()]
    if data.background_dir is not None:
        frames += [
            LabelledImage(p.name, truth_boxes([]), path=p)
            for p in sorted(data.background_dir.iterdir())
            if p.suffix.lower() in IMAGE_SUFFIXES
        ]
    mining: list[LabelledImage] = []
    if data.mine_frames:
        if not frames:
            raise DatasetError("mining needs full frames: give a box CSV (--boxes) and/or --backgrounds")
        pick = np.random.default_rng(seed).permutation(len(frames))[: data.mine_frames]
        mining = [frames[i] for i in sorted(pick)]
    validation: list[LabelledImage] = []
    if data.validation_csv is not None:
        validation = read_labelled_csv(
            data.validation_csv, catalogue.codes, data.validation_root, check_boxes=True
        )
    record = {
        **{k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(data).items()},
        "examples": examples.counts(),
        "negatives": len(negatives),
        "mining_frames": [f.name for f in mining],
        "validation_images": len(validation),
    }
    gate_frames = [f for f in frames if len(f.truth)] if gate else []
    return RecipeData(examples, negatives, validation, mining, gate_frames, record)


def _boxes(xyxy: np.ndarray) -> Any:
    return truth_boxes([(b.tolist(), "sign") for b in np.asarray(xyxy).reshape(-1, 4)])


def train_from_files(
    data: TrainingData,
    config: RecipeConfig,
    catalogue_path: Path | None = None,
    features_path: Path | None = None,
    provenance: dict[str, Any] | None = None,
) -> DetectorModel:
    """``geosigns train forest``: read the catalogue, feature network, examples and frames; run the recipe."""
    from geosigns.catalogue import load_catalogue
    from geosigns.detect.features import load_feature_net

    catalogue = load_catalogue(catalogue_path)
    feature_net, feature_info = load_feature_net(features_path)
    recipe_data = recipe_data_from_files(data, catalogue, config.train.seed, config.gate is not None)
    record = {
        "catalogue": str(catalogue_path) if catalogue_path else "built-in",
        "features": str(features_path) if features_path else "built-in",
        **(provenance or {}),
    }
    return train_recipe(recipe_data, catalogue, feature_net, feature_info, config, record)
