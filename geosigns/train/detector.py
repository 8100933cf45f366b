"""Training a detector from few examples: relu3 features → random forest (+ optional linear head).

The fitting step of :mod:`geosigns.train.recipe` (the recipe behind ``geosigns train forest``: mining,
thresholds, the choice of head and the gate) and of the benchmarks that fit from cached features.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from sklearn.linear_model import LogisticRegression

from geosigns.catalogue import Catalogue
from geosigns.detect.fcn import FcnFeatures, LinearHead, feature_dim
from geosigns.detect.features import FeatureNet, FeatureNetInfo, preprocess
from geosigns.detect.forest import ForestConfig, forest_to_arrays, train_forest
from geosigns.detect.model import BACKGROUND, NON_SIGN, OTHER, DetectorModel, ScaleConfig
from geosigns.errors import DatasetError
from geosigns.train.examples import (
    IMAGE_SUFFIXES,
    ExampleSet,
    augment,
    boxes_by_image,
    read_box_csv,
    read_crop_folder,
    sample_background,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    """What to train. ``combine="forest"`` is the paper's detector; the others add a linear head.

    ``augment_copies`` jittered views are added per sign example (still the same labelled examples).
    ``default_threshold`` is t_c for every class until thresholds are tuned on validation images.
    """

    forest: ForestConfig = field(default_factory=ForestConfig)
    combine: str = "forest"
    head_c: float = 1.0
    head_class_weight: str | None = "balanced"
    augment_copies: int = 0
    scales: ScaleConfig = field(default_factory=ScaleConfig)
    default_threshold: float = 0.5
    class_nms_iou: float = 0.5
    colour_cells: bool = False
    seed: int = 0


@torch.no_grad()
def patch_features(
    feature_net: FeatureNet, patches: np.ndarray, colour: bool = False, batch: int = 512
) -> np.ndarray:
    """Feature vectors (N, D) of uint8 RGB patches (N, 32, 32, 3): relu3 (+ colour layout), computed
    exactly as the fully convolutional detector computes them."""
    body = FcnFeatures(feature_net, colour)
    out = [body(preprocess(patches[i : i + batch])).flatten(1).numpy() for i in range(0, len(patches), batch)]
    return np.concatenate(out) if out else np.zeros((0, 0), np.float32)


def class_list(catalogue: Catalogue, labels: Sequence[str]) -> tuple[str, ...]:
    """Output columns: the catalogue's codes that have examples (catalogue order), then background/other."""
    present = set(labels)
    codes = [c for c in catalogue.codes if c in present]
    return (*codes, *[c for c in NON_SIGN if c == BACKGROUND or c in present])


def train_detector(
    examples: ExampleSet,
    negatives: ExampleSet,
    catalogue: Catalogue,
    feature_net: FeatureNet,
    feature_info: FeatureNetInfo,
    config: TrainConfig,
    provenance: dict[str, Any] | None = None,
) -> DetectorModel:
    """Fit a detector on sign examples (labels = catalogue codes, or ``other`` for non-catalogue signs)
    and negatives (``background``). Returns the model with thresholds = ``config.default_threshold``."""
    train, _ = training_set(examples, negatives, catalogue, config)
    x = patch_features(feature_net, train.patches, config.colour_cells)
    return fit_detector(x, train.labels.astype(str), catalogue, feature_net, feature_info, config, provenance)


def training_set(
    examples: ExampleSet, negatives: ExampleSet, catalogue: Catalogue, config: TrainConfig
) -> tuple[ExampleSet, np.ndarray]:
    """Examples and negatives checked and joined, with ``config.augment_copies`` jittered views of every
    sign example (seeded by ``config.seed``), and each row's origin: the row it is a view of (itself for
    a real example), so that an example held out takes its views along."""
    bad = sorted({str(c) for c in examples.labels} - set(catalogue.codes) - {OTHER})
    if bad:
        raise DatasetError(f"examples labelled {', '.join(bad)} are not in the catalogue")
    if not (examples.labels != OTHER).any():  # 'other' alone is no class to detect
        raise DatasetError(
            "no examples of a catalogue sign class given (only 'other' or none); name folders or box "
            "classes by their catalogue code, e.g. DE_237 or DE:237"
        )
    if not len(negatives):
        raise DatasetError("no background examples given; the forest needs negatives to learn 'no sign'")
    rng = np.random.default_rng(config.seed)
    train = ExampleSet.concat([examples, negatives])
    origin = np.arange(len(train))
    if config.augment_copies:
        signs = examples.labels != OTHER
        extra = augment(examples.patches[signs], config.augment_copies, rng)
        labels = np.repeat(examples.labels[signs], config.augment_copies)
        sources = np.repeat(examples.sources[signs], config.augment_copies)
        train = ExampleSet.concat([train, ExampleSet(extra, labels, sources)])
        origin = np.concatenate([origin, np.repeat(np.flatnonzero(signs), config.augment_copies)])
    return train, origin


def fit_detector(
    features: np.ndarray,
    labels: np.ndarray,
    catalogue: Catalogue,
    feature_net: FeatureNet,
    feature_info: FeatureNetInfo,
    config: TrainConfig,
    provenance: dict[str, Any] | None = None,
) -> DetectorModel:
    """The forest (and head) from ready feature vectors (N, D) and their string labels; lets callers add
    negatives mined straight from cached feature maps."""
    dim = feature_dim(config.colour_cells)
    if features.ndim != 2 or features.shape[1] != dim:
        raise ValueError(f"expected feature vectors of length {dim}, got an array of shape {features.shape}")
    classes = class_list(catalogue, list(labels))
    column = {code: i for i, code in enumerate(classes)}
    y = np.array([column[str(c)] for c in labels], dtype=np.int64)
    codes, counts = np.unique(labels, return_counts=True)
    log.info("training on %s", dict(zip(codes.tolist(), counts.tolist(), strict=True)))
    forest = None
    if config.combine != "head":
        forest = forest_to_arrays(train_forest(features, y, config.forest), n_classes=len(classes))
    head = None
    if config.combine != "forest":
        head = fit_linear_head(
            features, y, len(classes), config.head_c, config.head_class_weight, config.seed
        )
    sign_codes = [c for c in classes if c not in NON_SIGN]
    record = {
        "train_counts": dict(zip(codes.tolist(), counts.tolist(), strict=True)),
        "train_config": asdict(config),
        "feature_net": feature_info.metadata,
        **(provenance or {}),
    }
    return DetectorModel(
        feature_net=feature_net,
        feature_info=feature_info,
        classes=classes,
        catalogue=catalogue,
        forest=forest,
        head=head,
        combine=config.combine,
        scales=config.scales,
        thresholds=dict.fromkeys(sign_codes, config.default_threshold),
        class_nms_iou=config.class_nms_iou,
        provenance=record,
        colour_cells=config.colour_cells,
    )


def fit_linear_head(
    x: np.ndarray, y: np.ndarray, n_classes: int, c: float, class_weight: str | None, seed: int
) -> LinearHead:
    """Multinomial logistic regression on standardised features, folded back into one affine map over
    the raw features and scattered to all n_classes output columns."""
    mean, std = x.mean(axis=0), x.std(axis=0) + 1e-6
    model = LogisticRegression(C=c, class_weight=class_weight, max_iter=3000, random_state=seed)
    model.fit((x - mean) / std, y)
    coef, intercept = model.coef_, model.intercept_
    if len(model.classes_) == 2:  # scikit-learn keeps one row for two classes: softmax([-z/2, z/2])
        coef = np.vstack([-coef / 2, coef / 2])
        intercept = np.array([-intercept[0] / 2, intercept[0] / 2])
    weight = np.zeros((n_classes, x.shape[1]), dtype=np.float32)
    bias = np.full(n_classes, -1e4, dtype=np.float32)  # classes without examples never win
    weight[model.classes_] = (coef / std).astype(np.float32)
    bias[model.classes_] = (intercept - (coef * mean / std).sum(axis=1)).astype(np.float32)
    return LinearHead(weight, bias)


@dataclass(frozen=True)
class TrainingData:
    """Where the examples come from (see docs: a crop folder and/or full images with a box CSV)."""

    crop_dir: Path | None = None
    box_csv: Path | None = None
    image_root: Path | None = None
    background_dir: Path | None = None
    n_background: int = 2000
    validation_csv: Path | None = None
    """Validation frames: a box CSV like the training one (its images never trained on)."""
    validation_root: Path | None = None
    mine_frames: int = 0
    """How many of the box CSV's and background folder's images to mine hard negatives on."""


def load_training_data(data: TrainingData, codes: Sequence[str], seed: int) -> tuple[ExampleSet, ExampleSet]:
    """Sign examples and background patches. Background windows come from ``background_dir`` and from
    the box CSV's images (never touching a labelled box)."""
    if data.crop_dir is None and data.box_csv is None:
        raise DatasetError("give labelled examples: a crop folder (--examples) and/or a box CSV (--boxes)")
    sets = []
    avoid: dict[Path, np.ndarray] = {}
    if data.crop_dir is not None:
        sets.append(read_crop_folder(data.crop_dir, [*codes, OTHER, BACKGROUND]))
    if data.box_csv is not None:
        boxed = read_box_csv(data.box_csv, [*codes, OTHER], data.image_root)
        sets.append(boxed)
        avoid = boxes_by_image(data.box_csv, data.image_root)
    examples = ExampleSet.concat(sets)
    given_negatives = examples.labels == BACKGROUND
    negatives = examples.take(given_negatives)
    examples = examples.take(~given_negatives)
    images = list(avoid)
    if data.background_dir is not None:
        if not data.background_dir.is_dir():
            raise DatasetError(f"background folder {data.background_dir} does not exist")
        images += sorted(p for p in data.background_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if images and data.n_background:
        sampled = sample_background(images, data.n_background, np.random.default_rng(seed), avoid)
        negatives = ExampleSet.concat([negatives, sampled])
    return examples, negatives
