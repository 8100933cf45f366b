"""CNN^F learns the detector's classes too: the feature network and a linear head trained together on windows.

The paper's detector keeps CNN^F as trained on GTSRB and fits a forest on its relu3 features from ~15
examples per class (:mod:`geosigns.train.recipe`, still what ``geosigns train forest`` runs). When many
rendered examples are available (the drawings are free), the features themselves can learn the new
classes and, above all, what background looks like to a 32×32 window: the shipped few-shot model put about
one false box per frame on facades and plain background. Here the whole network is trained on detection
windows (:mod:`geosigns.train.windows`: positives as the pyramid sees a sign, near misses and background
as background) through a new 1×1 head over relu3, which becomes the detector's linear head
(``combine="head"``).

A quarter of every batch stays GTSRB crops through CNN^F's own 43-class head, so the network remains a
GTSRB classifier (its test accuracy after fine-tuning is recorded) and the features do not collapse onto
the rendered drawings. Windows are stored as canvases a little larger than a patch and get the GTSRB
trainer's augmentation, with less geometric jitter (the windows already carry the pyramid's).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from geosigns.catalogue import Catalogue, spelled_code
from geosigns.detect.fcn import LinearHead
from geosigns.detect.features import FEATURE_DIM, FeatureNet, FeatureNetInfo
from geosigns.detect.gate import WindowGate
from geosigns.detect.model import OTHER, DetectorModel, ScaleConfig
from geosigns.errors import DatasetError, ModelFileError
from geosigns.evaluate.detection import truth_boxes
from geosigns.evaluate.labelled import LabelledImage, read_labelled_csv
from geosigns.provenance import finite, git_revision
from geosigns.train import feature_net as fn
from geosigns.train.detector import class_list
from geosigns.train.examples import ExampleSet
from geosigns.train.gtsrb import GtsrbCrops
from geosigns.train.mining import mine_hard_negatives
from geosigns.train.thresholds import FALSE_BOX_BUDGET, PART_BONUS_CHOICES, SHRINK_BOXES, tune_box_rules

log = logging.getLogger(__name__)

CANVAS_PX = 40
"""Window canvases: the 32 px window and 4 px of context on each side (room for the trainer's shifts)."""
WINDOW_AUGMENT = replace(
    fn.TrainConfig(), scale_range=1.06, shift_px=1.0, rotation_deg=4.0, shear=0.05, p_cutout=0.1
)
"""Augmentation of the window canvases: photometric as for GTSRB, geometric only a little."""


@dataclass(frozen=True)
class FinetuneConfig:
    """The fine-tuning recipe (module docstring); SGD with a one-cycle schedule, as CNN^F's own training."""

    epochs: int = 6
    batch_size: int = 256
    gtsrb_fraction: float = 0.25
    max_lr: float = 0.04
    weight_decay: float = 5e-4
    label_smoothing: float = 0.05
    head_dropout: float = 0.2
    seed: int = 0
    n_threads: int = 2


@dataclass(frozen=True)
class Finetuned:
    feature_net: FeatureNet
    head: LinearHead
    record: dict[str, Any]


class _Joint(nn.Module):
    def __init__(self, net: FeatureNet, n_classes: int, dropout: float) -> None:
        super().__init__()
        self.net = net
        self.head = nn.Sequential(nn.Dropout(dropout), nn.Conv2d(FEATURE_DIM, n_classes, 1))

    def forward(self, x: torch.Tensor, n_windows: int) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.net.features(x)
        windows = self.head(features[:n_windows]).mean(dim=(2, 3))
        gtsrb = self.net.head(features[n_windows:]).mean(dim=(2, 3))
        return windows, gtsrb


def _copy(net: FeatureNet) -> FeatureNet:
    out = FeatureNet(n_classes=net.n_classes)
    out.load_state_dict(net.state_dict())
    return out


def finetune(
    feature_net: FeatureNet,
    class_ids: Sequence[int],
    windows: ExampleSet,
    classes: Sequence[str],
    gtsrb: GtsrbCrops | None,
    config: FinetuneConfig = FinetuneConfig(),
    start: Finetuned | None = None,
) -> Finetuned:
    """Train a copy of ``feature_net`` (GTSRB outputs ``class_ids``) and a head over ``classes`` on the
    window canvases (N, S, S, 3), S ≥ 32, labelled with ``classes``; ``start`` continues an earlier run
    (its network and head) instead, e.g. after hard negatives were added."""
    if not len(windows):
        raise ValueError("no training windows")
    unknown = sorted(set(windows.labels.astype(str)) - set(classes))
    if unknown:
        raise ValueError(f"window labels {unknown} are not among the classes {list(classes)}")
    started = time.time()
    torch.set_num_threads(config.n_threads)
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    net = _copy(start.feature_net if start is not None else feature_net)
    joint = _Joint(net, len(classes), config.head_dropout)
    if start is not None:
        with torch.no_grad():
            conv = joint.head[1]
            assert isinstance(conv, nn.Conv2d) and conv.bias is not None
            conv.weight.copy_(torch.from_numpy(start.head.weight).view_as(conv.weight))
            conv.bias.copy_(torch.from_numpy(start.head.bias))
    column = {c: i for i, c in enumerate(classes)}
    labels = torch.tensor([column[str(v)] for v in windows.labels])
    canvases = torch.from_numpy(np.ascontiguousarray(windows.patches)).permute(0, 3, 1, 2).contiguous()
    counts = torch.bincount(labels, minlength=len(classes)).float()
    weight = counts[labels].rsqrt()  # class probability proportional to sqrt(class size), as for GTSRB
    n_gtsrb = round(config.batch_size * config.gtsrb_fraction) if gtsrb is not None else 0
    n_win = config.batch_size - n_gtsrb
    if gtsrb is not None:
        label_of = {int(c): i for i, c in enumerate(class_ids)}
        known = np.isin(gtsrb.class_ids, list(label_of))
        if not known.any():
            raise DatasetError(
                f"--gtsrb holds none of the {len(class_ids)} GTSRB classes the feature network was trained "
                "on; pass the GTSRB folder it was trained from"
            )
        if not known.all():  # CNN^F's own head has no output for them
            log.warning(
                "--gtsrb: %d crops of classes the feature network lacks left out", int((~known).sum())
            )
            gtsrb = replace(gtsrb, images=gtsrb.images[known], class_ids=gtsrb.class_ids[known])
        gtsrb_labels = torch.tensor([label_of[int(c)] for c in gtsrb.class_ids])
        gtsrb_canvases = torch.from_numpy(gtsrb.images).permute(0, 3, 1, 2).contiguous()
        gtsrb_weight = torch.bincount(gtsrb_labels).float()[gtsrb_labels].rsqrt()
    decay = [p for p in joint.parameters() if p.ndim > 1]
    no_decay = [p for p in joint.parameters() if p.ndim <= 1]
    optimizer = torch.optim.SGD(
        [{"params": decay, "weight_decay": config.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
        lr=config.max_lr,
        momentum=0.9,
        nesterov=True,
    )
    steps = max(1, len(labels) // n_win)
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=config.max_lr, total_steps=config.epochs * steps, pct_start=0.15
    )
    loss_fn = nn.CrossEntropyLoss(label_smoothing=config.label_smoothing)
    history = []
    for epoch in range(config.epochs):
        joint.train()
        order = torch.multinomial(weight, steps * n_win, replacement=True, generator=gen)
        if n_gtsrb:
            gtsrb_order = torch.multinomial(gtsrb_weight, steps * n_gtsrb, replacement=True, generator=gen)
        total = correct = 0.0
        for step in range(steps):
            idx = order[step * n_win : (step + 1) * n_win]
            x = fn.augment(canvases[idx], WINDOW_AUGMENT, gen)
            y = labels[idx]
            if n_gtsrb:
                gidx = gtsrb_order[step * n_gtsrb : (step + 1) * n_gtsrb]
                x = torch.cat([x, fn.augment(gtsrb_canvases[gidx], fn.TrainConfig(), gen)])
            out, out_gtsrb = joint(x, n_win)
            loss = loss_fn(out, y)
            if n_gtsrb:
                loss = loss + loss_fn(out_gtsrb, gtsrb_labels[gidx]) * (n_gtsrb / n_win)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            schedule.step()
            total += loss.item()
            correct += float((out.argmax(1) == y).float().mean())
        history.append(
            {"epoch": epoch + 1, "loss": round(total / steps, 4), "accuracy": round(correct / steps, 4)}
        )
        log.info(
            "fine-tune epoch %d/%d: %s (%.0f s)", epoch + 1, config.epochs, history[-1], time.time() - started
        )
    joint.eval()
    net.eval()
    conv = joint.head[1]
    assert isinstance(conv, nn.Conv2d) and conv.bias is not None
    head = LinearHead(
        conv.weight.detach().reshape(len(classes), FEATURE_DIM).numpy().astype(np.float32),
        conv.bias.detach().numpy().astype(np.float32),
    )
    record = {
        "config": asdict(config),
        "windows": {c: int(n) for c, n in zip(classes, counts.tolist(), strict=True)},
        "gtsrb_crops": 0 if gtsrb is None else len(gtsrb.class_ids),
        "history": history,
        "seconds": round(time.time() - started),
        "continued": start is not None,
    }
    return Finetuned(net, head, record)


# ---- the recipe: fine-tune, mine hard negatives, fine-tune further, t_c on validation ---------------------


@dataclass(frozen=True)
class FinetuneRecipe:
    """Everything after the data: the two rounds of training around one round of hard-negative mining."""

    finetune: FinetuneConfig = FinetuneConfig()
    mine_limit: int = 4000
    """At most this many mined windows (the highest-scoring false boxes)."""
    mine_epochs: int = 2
    mine_lr_factor: float = 0.25
    """The second round's peak learning rate, as a fraction of the first's."""
    default_threshold: float = 0.5
    """t_c while mining (mining keeps every candidate down to t_min; t_c only matters for the record)."""
    canvas_px: int = CANVAS_PX
    false_box_budget: float | None = FALSE_BOX_BUDGET
    """t_c rise until sign-free validation frames (a source without any true box) keep at most this
    many false boxes each (:func:`geosigns.train.thresholds.cap_false_boxes`); None: the F1 rule alone."""
    shrink_boxes: float = SHRINK_BOXES
    """Each class's best-F1 t_c is shrunk toward the pooled cut; this many validation boxes weigh half."""
    t_c_beta: float = 2.0
    """t_c by the best F-beta per class, before the false-box budget: 2, recall weighing twice, as the
    GTSDB-10 model's (the shipped model since session 24: its final boxes 0.842 → 0.852 mAP on the test
    scenes, 0.04 → 0.07 false boxes per sign-free frame, the fused signs of ``benchmarks/tours``
    unchanged: ``benchmarks/default_model/final_boxes.md``, ``benchmarks/tours/results-before-ends.md``)."""
    part_bonus: str = "off"
    """The parts bonus: ``off``, ``on``, or ``auto`` (by validation mAP, like the other box rules). Off
    by default: chosen by validation mAP it won twice on per-frame boxes (test mAP 0.90 both times) and
    lost end to end both times, precision of fused signs 0.936 against 0.985 and 0.992 without it (a
    composite sign lifted over its part's post in every frame fuses into a confirmed false sign;
    ``benchmarks/default_model/finetuned-retuned-bonus-session12.md`` and
    ``finetuned-800x8-retuned-session11.md``). A softmax head already scores a composite on its own."""

    def __post_init__(self) -> None:
        if not self.t_c_beta > 0:
            raise ValueError(f"t_c_beta must be > 0, not {self.t_c_beta}")
        if self.part_bonus not in PART_BONUS_CHOICES:
            raise ValueError(
                f"part_bonus must be one of {', '.join(PART_BONUS_CHOICES)}, not {self.part_bonus!r}"
            )


@dataclass(frozen=True)
class FinetuneData:
    """Training windows (canvases of ``canvas_px``) and the frames the recipe detects on."""

    windows: ExampleSet
    validation: Sequence[LabelledImage]
    """Frames with the catalogue-class boxes: t_c per class by F1 there."""
    mining: Sequence[LabelledImage] = ()
    """Frames with *every* sign boxed (or none, sign-free): their false boxes become background."""
    gtsrb: GtsrbCrops | None = None
    """GTSRB crops (44 px canvases) for CNN^F's own head; None: the detector head alone."""
    record: dict[str, Any] = field(default_factory=dict)


def train_finetuned(
    data: FinetuneData,
    catalogue: Catalogue,
    feature_net: FeatureNet,
    feature_info: FeatureNetInfo,
    scales: ScaleConfig,
    gate: WindowGate | None,
    recipe: FinetuneRecipe = FinetuneRecipe(),
    provenance: dict[str, Any] | None = None,
    start: DetectorModel | None = None,
) -> DetectorModel:
    """Fine-tune, mine on ``data.mining``, fine-tune on everything, tune t_c on ``data.validation``.

    ``start``, a model this recipe built on the same windows, skips the first round: it is the model
    that mines (one more round of hard negatives, as bootstrapping repeats it), and its rounds stay in
    the record before the new one."""
    if not data.validation or not any(len(im.truth) for im in data.validation):
        raise DatasetError(
            "fine-tuning tunes t_c on validation frames: give a validation box CSV with boxes of the "
            "catalogue's classes (images never trained on)"
        )
    revision = git_revision()
    classes = class_list(catalogue, data.windows.labels.astype(str).tolist())
    config = recipe.finetune
    earlier: dict[str, Any] = {}
    first: Finetuned | None = None
    if start is not None:
        if start.head is None or list(start.classes) != list(classes):
            raise ModelFileError(
                f"the model to continue has classes {list(start.classes)}"
                + ("" if start.head is not None else " and no linear head")
                + f"; continue a model this recipe built from the same data (classes {list(classes)})"
            )
        earlier = dict(start.provenance.get("finetune", {}))
        first = Finetuned(start.feature_net, start.head, {})  # its rounds are in ``earlier``

    def as_model(tuned: Finetuned, thresholds: dict[str, float]) -> DetectorModel:
        return DetectorModel(
            feature_net=tuned.feature_net,
            feature_info=feature_info,
            classes=classes,
            catalogue=catalogue,
            forest=None,
            head=tuned.head,
            combine="head",
            scales=scales,
            thresholds=thresholds,
            gate=gate,
        )

    if first is None:
        first = finetune(feature_net, feature_info.class_ids, data.windows, classes, data.gtsrb, config)
    default_t = {c: recipe.default_threshold for c in catalogue.codes}
    windows, mined_n, false_n, tuned = data.windows, 0, 0, first
    if data.mining:
        mined, false_n = mine_hard_negatives(
            as_model(first, default_t), data.mining, recipe.mine_limit, canvas_px=recipe.canvas_px
        )
        mined_n = len(mined)
        windows = ExampleSet.concat([data.windows, mined])
        second = replace(config, epochs=recipe.mine_epochs, max_lr=config.max_lr * recipe.mine_lr_factor)
        tuned = finetune(feature_net, feature_info.class_ids, windows, classes, data.gtsrb, second, first)
    model, thresholds, rules = tune_box_rules(
        as_model(tuned, default_t),
        data.validation,
        recipe.default_threshold,
        false_box_budget=recipe.false_box_budget,
        shrink_boxes=recipe.shrink_boxes,
        bonus_choices=PART_BONUS_CHOICES[recipe.part_bonus],
        beta=recipe.t_c_beta,
    )
    thresholds.warn_fallbacks()
    record = {
        "recipe": asdict(recipe),
        "data": data.record,
        "rounds": (earlier.get("rounds", []) if start is not None else [first.record])
        + ([tuned.record] if tuned is not first else []),
        "mined": mined_n,
        "mining_false_boxes": false_n,
        "mining_frames": len(data.mining),
        **({"continued_from": _continued(start, earlier)} if start is not None else {}),
        "validation_images": len(data.validation),
        "thresholds": thresholds.record(),
        "box_rules": rules,
    }
    info = FeatureNetInfo(
        class_ids=feature_info.class_ids,
        metadata={**feature_info.metadata, "fine_tuned": {"git_revision": revision, **record}},
    )
    return replace(
        model,
        feature_info=info,
        provenance=finite(
            {
                "git_revision": revision,
                **(provenance or {}),
                "recipe": "geosigns.train.finetune.train_finetuned",
                "finetune": record,
                "train_counts": windows.counts(),
                "metrics": {"validation": {"map": round(thresholds.mean_ap, 4)}},
                "gate": None if gate is None else gate.metadata,
            }
        ),
    )


def _continued(start: DetectorModel, earlier: dict[str, Any]) -> dict[str, Any]:
    """What a continued model keeps of the model it started from (its own mining and revision)."""
    return {
        "command": start.provenance.get("command"),
        "git_revision": start.provenance.get("git_revision"),
        "data": start.provenance.get("data"),
        **{k: earlier.get(k) for k in ("mined", "mining_false_boxes", "mining_frames", "recipe")},
    }


# ---- geosigns train finetune: the recipe from files -----------------------------------------------------


@dataclass(frozen=True)
class FinetuneFiles:
    """Where ``geosigns train finetune`` reads its data (box CSVs as for ``train forest``)."""

    box_csv: Path
    """Training frames: every sign in them boxed (catalogue classes by code, any other sign as ``other``
    or its own code; a row with only ``image`` is a sign-free frame)."""
    validation_csv: Path
    image_root: Path | None = None
    validation_root: Path | None = None
    background_dir: Path | None = None
    """Street images without signs: background windows and mining frames."""
    gtsrb_root: Path | None = None
    """GTSRB (Train.csv …) for CNN^F's own head beside the detector head; None: the detector head only."""
    per_box: int = 3
    near_misses: int = 1
    backgrounds_per_frame: int = 20
    mine_frames: int = 40
    gtsrb_crops: int = 20000


def gtsrb_canvases(root: Path, n: int, seed: int, class_ids: Sequence[int] | None = None) -> GtsrbCrops:
    """``n`` random GTSRB training crops as the feature-net trainer's canvases (CNN^F's own head)."""
    from geosigns.detect.features import PATCH_PX, SIGN_FRACTION
    from geosigns.train.gtsrb import load_crops

    canvas = fn.CANVAS_PX
    crops = load_crops(root, "train", canvas, SIGN_FRACTION * PATCH_PX / canvas, classes=class_ids)
    keep = np.random.default_rng(seed).permutation(len(crops.class_ids))[:n]
    return replace(crops, images=crops.images[keep], class_ids=crops.class_ids[keep], paths=())


def finetune_data_from_files(files: FinetuneFiles, catalogue: Catalogue, seed: int) -> FinetuneData:
    """Windows of every training frame (:func:`geosigns.train.windows.image_windows`), background windows
    of the sign-free images, mining frames picked at random among both, the validation frames."""
    from geosigns.train.examples import IMAGE_SUFFIXES
    from geosigns.train.windows import image_windows

    codes = set(catalogue.codes)
    validation = read_labelled_csv(  # checked first: training frames take minutes to cut
        files.validation_csv, catalogue.codes, files.validation_root, check_boxes=True
    )
    frames = read_labelled_csv(files.box_csv, None, files.image_root)
    if files.background_dir is not None:
        frames += [
            LabelledImage(p.name, truth_boxes([]), path=p)
            for p in sorted(files.background_dir.iterdir())
            if p.suffix.lower() in IMAGE_SUFFIXES
        ]
    written = sorted({str(c) for f in frames for c in f.truth.labels})
    spelled = {c: spelled_code(c, codes) or OTHER for c in written}  # DE_240 is DE:240, as elsewhere
    others = [c for c in written if spelled[c] == OTHER and c != OTHER]
    if others:  # documented (other signs under their own code), but a misspelt class would vanish
        log.warning(
            "%s: classes not in the catalogue train as '%s': %s", files.box_csv, OTHER, ", ".join(others)
        )
    parts = []
    for i, frame in enumerate(frames):
        labels = [spelled[c] for c in frame.truth.labels.astype(str)]
        parts.append(
            image_windows(
                frame.rgb(),
                frame.truth.xyxy,
                labels,
                np.random.default_rng([seed, i]),
                frame.name,
                files.per_box,
                files.near_misses,
                files.backgrounds_per_frame,
                CANVAS_PX,
            )
        )
    windows = ExampleSet.concat(parts)
    if not any(c in codes for c in windows.labels.astype(str)):
        raise DatasetError(
            f"{files.box_csv} has no box of the catalogue's classes ({', '.join(catalogue.codes)})"
        )
    pick = np.random.default_rng(seed).permutation(len(frames))[: files.mine_frames]
    mining = [frames[i] for i in sorted(pick)]
    gtsrb = None if files.gtsrb_root is None else gtsrb_canvases(files.gtsrb_root, files.gtsrb_crops, seed)
    record = {
        **{k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(files).items()},
        "frames": len(frames),
        "windows": windows.counts(),
        "validation_images": len(validation),
    }
    return FinetuneData(windows, validation, mining, gtsrb, record)


def finetune_from_files(
    files: FinetuneFiles,
    recipe: FinetuneRecipe,
    base: DetectorModel,
    catalogue_path: Path | None = None,
    features_path: Path | None = None,
    provenance: dict[str, Any] | None = None,
    start: DetectorModel | None = None,
) -> DetectorModel:
    """``geosigns train finetune``: the catalogue, CNN^F and data from files; pyramid and window gate from
    ``base`` (a model whose gate was trained on true sign windows, e.g. the shipped one); ``start``: one
    more round of mining for a model built from the same files (:func:`train_finetuned`)."""
    from geosigns.catalogue import load_catalogue
    from geosigns.detect.features import load_feature_net

    catalogue = load_catalogue(catalogue_path)
    feature_net, feature_info = load_feature_net(features_path)
    data = finetune_data_from_files(files, catalogue, recipe.finetune.seed)
    record = {
        "catalogue": str(catalogue_path) if catalogue_path else "built-in",
        "features": str(features_path) if features_path else "built-in",
        **(provenance or {}),
    }
    return train_finetuned(
        data, catalogue, feature_net, feature_info, base.scales, base.gate, recipe, record, start
    )
