"""Train and evaluate the feature network on GTSRB, on a CPU, in minutes (paper §VI-B).

All crops are read into memory once as uint8 canvases a little larger than a patch; each batch is
augmented on tensors (random scale, shift, rotation, brightness/contrast/colour, blur, noise, and a
JPEG-recompressed copy of the canvas prepared at load time), so the loop needs no worker processes.
Classes are sampled with probability proportional to the square root of their size, which stops the
large speed-limit classes from dominating without repeating the rarest ones too often.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from geosigns import provenance
from geosigns.detect.features import (
    PATCH_PX,
    SIGN_FRACTION,
    FeatureNet,
    FeatureNetInfo,
    normalize,
    preprocess,
)
from geosigns.errors import DatasetError
from geosigns.train.gtsrb import N_CLASSES, load_crops, read_index

log = logging.getLogger(__name__)

CANVAS_PX = 44
"""Side of the stored training canvas: room around the 32 px patch for shifts, rotations and zoom-out."""
GTSDB10_CLASSES = (1, 2, 11, 12, 13, 14, 17, 18, 25, 38)
"""GTSRB ids of the ten GTSDB classes held out of model 2 for the few-shot detector benchmark."""


@dataclass(frozen=True)
class TrainConfig:
    """The training recipe; the defaults are the recipe of the shipped models."""

    epochs: int = 40
    batch_size: int = 256
    max_lr: float = 0.1
    weight_decay: float = 5e-4
    label_smoothing: float = 0.1
    seed: int = 0
    exclude_classes: tuple[int, ...] = ()
    n_threads: int = 2
    scale_range: float = 1.2
    """Sign size varies by up to this factor either way (the detector's scale step is 1.3)."""
    shift_px: float = 3.0
    """Largest shift of the sign centre, in patch pixels (under the detector's stride of 4)."""
    rotation_deg: float = 10.0
    shear: float = 0.15
    """Largest horizontal shear (tan of the angle): a cheap stand-in for signs seen from the side."""
    p_cutout: float = 0.25
    cutout_px_range: tuple[int, int] = (6, 12)
    """A grey square of this side hides part of the sign, so no single pictogram detail decides the class
    (GTSRB test errors come as whole tracks of one sign with a plate, a sticker or a shadow)."""
    jpeg_quality_range: tuple[int, int] = (40, 85)
    p_jpeg: float = 0.3
    p_blur: float = 0.2
    blur_sigma_range_px: tuple[float, float] = (0.3, 0.9)
    p_noise: float = 0.2


@dataclass(frozen=True)
class Evaluation:
    """Accuracy of a feature network's classifier head on the GTSRB test split."""

    accuracy: float
    n: int
    per_class: dict[int, dict[str, float]]
    """class id -> {"n": test images, "accuracy": fraction correct}."""
    confused_pairs: list[dict[str, int]]
    """Most frequent mistakes, largest first: {"true": id, "predicted": id, "count": n}."""

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["per_class"] = {str(k): v for k, v in self.per_class.items()}
        return out


_TRAINING_CODE = ("detect/features.py", "train/gtsrb.py", "train/feature_net.py")


def git_revision() -> str:
    """The commit the training code came from ('-dirty' if that code has local changes)."""
    return provenance.git_revision(_TRAINING_CODE)


def _jpeg_copies(
    canvases: np.ndarray, quality_range: tuple[int, int], rng: np.random.Generator
) -> np.ndarray:
    qualities = rng.integers(quality_range[0], quality_range[1] + 1, size=len(canvases))
    out = np.empty_like(canvases)
    for i, (canvas, quality) in enumerate(zip(canvases, qualities, strict=True)):
        ok, buffer = cv2.imencode(".jpg", canvas, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        out[i] = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED) if ok else canvas
    return out  # channel order is irrelevant: encode and decode use the same one


def _gaussian_kernel(sigma: float) -> torch.Tensor:
    radius = max(1, math.ceil(2.5 * sigma))
    t = torch.arange(-radius, radius + 1, dtype=torch.float32)
    k = torch.exp(-(t**2) / (2 * sigma**2))
    return k / k.sum()


def _blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    k = _gaussian_kernel(sigma)
    r = len(k) // 2
    x = F.pad(x, (r, r, r, r), mode="replicate")
    x = F.conv2d(x, k.view(1, 1, 1, -1).expand(3, 1, 1, -1), groups=3)
    return F.conv2d(x, k.view(1, 1, -1, 1).expand(3, 1, -1, 1), groups=3)


def augment(canvases_uint8: torch.Tensor, cfg: TrainConfig, gen: torch.Generator) -> torch.Tensor:
    """Random 32×32 training patches (N, 3, 32, 32), normalised, from uint8 canvases (N, 3, C, C)."""
    n, _, canvas_px, _ = canvases_uint8.shape

    def uniform(lo: float, hi: float, size: int = n) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(size, generator=gen)

    x = canvases_uint8.float() / 255.0
    zoom = torch.exp(uniform(-math.log(cfg.scale_range), math.log(cfg.scale_range)))
    angle = torch.deg2rad(uniform(-cfg.rotation_deg, cfg.rotation_deg))
    aspect = torch.exp(uniform(-0.08, 0.08))
    shear = uniform(-cfg.shear, cfg.shear)
    half = PATCH_PX / canvas_px / zoom  # half-extent of the patch in the canvas's normalised coordinates
    theta = torch.zeros(n, 2, 3)
    theta[:, 0, 0] = half * aspect * torch.cos(angle)
    theta[:, 0, 1] = half * (shear * torch.cos(angle) - torch.sin(angle))
    theta[:, 1, 0] = half * aspect * torch.sin(angle)
    theta[:, 1, 1] = half * (shear * torch.sin(angle) + torch.cos(angle))
    theta[:, :, 2] = uniform(-1.0, 1.0, 2 * n).view(n, 2) * (2.0 * cfg.shift_px / canvas_px)
    grid = F.affine_grid(theta, [n, 3, PATCH_PX, PATCH_PX], align_corners=False)
    x = F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)

    blurred = torch.rand(n, generator=gen) < cfg.p_blur
    if blurred.any():
        sigma = float(uniform(*cfg.blur_sigma_range_px, 1))
        x[blurred] = _blur(x[blurred], sigma)
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    contrast = uniform(0.6, 1.4).view(n, 1, 1, 1)
    brightness = torch.exp(uniform(-0.5, 0.5)).view(n, 1, 1, 1)
    colour = torch.exp(uniform(-0.1, 0.1, 3 * n)).view(n, 3, 1, 1)
    x = ((x - mean) * contrast + mean) * brightness * colour
    noisy = (torch.rand(n, generator=gen) < cfg.p_noise).float().view(n, 1, 1, 1)
    x = x + noisy * 0.03 * torch.randn(x.shape, generator=gen)
    x = cutout(x, cfg, gen)
    return normalize(x.clamp(0.0, 1.0))


def cutout(x: torch.Tensor, cfg: TrainConfig, gen: torch.Generator) -> torch.Tensor:
    """Cover a random square of a random subset of the patches with that patch's mean colour."""
    n, _, h, w = x.shape
    hit = torch.rand(n, generator=gen) < cfg.p_cutout
    if not hit.any():
        return x
    lo, hi = cfg.cutout_px_range
    side = torch.randint(lo, hi + 1, (n, 1, 1), generator=gen)
    top = (torch.rand(n, 1, 1, generator=gen) * (h - side + 1)).long()
    left = (torch.rand(n, 1, 1, generator=gen) * (w - side + 1)).long()
    rows = torch.arange(h).view(1, h, 1)
    cols = torch.arange(w).view(1, 1, w)
    inside = (rows >= top) & (rows < top + side) & (cols >= left) & (cols < left + side) & hit.view(n, 1, 1)
    fill = x.mean(dim=(2, 3), keepdim=True).expand_as(x)
    return torch.where(inside.unsqueeze(1), fill, x)


def train_feature_net(
    gtsrb_root: Path,
    cfg: TrainConfig,
    command: str = "",
) -> tuple[FeatureNet, FeatureNetInfo]:
    """Train CNN^F on GTSRB (without cfg.exclude_classes) and evaluate it on their test images."""
    started_s = time.time()
    revision = git_revision()  # now: the code may change on disk while training runs
    read_index(gtsrb_root, "test")  # the evaluation's index, before hours of training, not after
    torch.set_num_threads(cfg.n_threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    class_ids = tuple(c for c in range(N_CLASSES) if c not in set(cfg.exclude_classes))
    train = load_crops(
        gtsrb_root, "train", CANVAS_PX, SIGN_FRACTION * PATCH_PX / CANVAS_PX, classes=class_ids
    )
    class_ids = tuple(int(c) for c in np.unique(train.class_ids))
    if len(class_ids) < 2:  # a softmax over one class has no gradient: it would train nothing
        raise DatasetError(
            f"GTSRB under {gtsrb_root} holds training images of {len(class_ids)} class(es)"
            f"{' after --exclude-classes' if cfg.exclude_classes else ''}; a classifier needs at least 2"
        )
    label_of = {c: i for i, c in enumerate(class_ids)}
    labels = torch.tensor([label_of[int(c)] for c in train.class_ids])
    canvases = torch.from_numpy(train.images).permute(0, 3, 1, 2).contiguous()
    jpeg = torch.from_numpy(_jpeg_copies(train.images, cfg.jpeg_quality_range, rng)).permute(0, 3, 1, 2)
    counts = torch.bincount(labels, minlength=len(class_ids)).float()
    sample_weight = counts[labels].rsqrt()  # class probability proportional to sqrt(class size)

    net = FeatureNet(n_classes=len(class_ids))
    decay = [p for p in net.parameters() if p.ndim > 1]  # conv weights; not batch-norm or biases
    no_decay = [p for p in net.parameters() if p.ndim <= 1]
    optimizer = torch.optim.SGD(
        [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
        lr=cfg.max_lr,
        momentum=0.9,
        nesterov=True,
    )
    steps_per_epoch = max(1, len(labels) // cfg.batch_size)
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=cfg.max_lr, total_steps=cfg.epochs * steps_per_epoch, pct_start=0.2
    )
    loss_fn = torch.nn.CrossEntropyLoss(label_smoothing=cfg.label_smoothing)
    for epoch in range(cfg.epochs):
        net.train()
        order = torch.multinomial(
            sample_weight, steps_per_epoch * cfg.batch_size, replacement=True, generator=gen
        )
        total_loss = 0.0
        for step in range(steps_per_epoch):
            idx = order[step * cfg.batch_size : (step + 1) * cfg.batch_size]
            use_jpeg = (torch.rand(len(idx), generator=gen) < cfg.p_jpeg).view(-1, 1, 1, 1)
            batch = torch.where(use_jpeg, jpeg[idx], canvases[idx])
            loss = loss_fn(net(augment(batch, cfg, gen)), labels[idx])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            schedule.step()
            total_loss += loss.item()
        log.info(
            "epoch %d/%d: loss %.4f (%.0f s)",
            epoch + 1,
            cfg.epochs,
            total_loss / steps_per_epoch,
            time.time() - started_s,
        )
    net.eval()
    train_s = time.time() - started_s
    info = FeatureNetInfo(class_ids=class_ids, metadata={})
    evaluation = evaluate_feature_net(net, info, gtsrb_root, n_threads=cfg.n_threads)
    metadata: dict[str, Any] = {
        "command": command,
        "data": {
            "gtsrb_root": str(gtsrb_root),
            "train_images": len(labels),
            "train_skipped": len(train.skipped),
            "test_images": evaluation.n,
        },
        "git_revision": revision,
        "torch_version": torch.__version__,
        "train_config": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()},
        "epochs": cfg.epochs,
        "seed": cfg.seed,
        "train_time_s": round(train_s, 1),  # reading the data included, evaluation not
        "test": {"accuracy": evaluation.accuracy, "n": evaluation.n, "classes": len(class_ids)},
        "trained_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    return net, FeatureNetInfo(class_ids=class_ids, metadata=metadata)


def predict(net: FeatureNet, images_uint8_rgb: np.ndarray, batch_size: int = 1024) -> np.ndarray:
    """Classifier-head output index (not class id) for each 32×32 uint8 RGB patch (N, 32, 32, 3)."""
    net.eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(images_uint8_rgb), batch_size):
            out.append(net(preprocess(images_uint8_rgb[start : start + batch_size])).argmax(dim=1))
    return torch.cat(out).numpy() if out else np.zeros(0, dtype=np.int64)


def evaluate_feature_net(
    net: FeatureNet,
    info: FeatureNetInfo,
    gtsrb_root: Path,
    n_threads: int = 2,
    top_confusions: int = 15,
) -> Evaluation:
    """Accuracy on the GTSRB test images of the classes the net was trained on."""
    torch.set_num_threads(n_threads)
    test = load_crops(gtsrb_root, "test", PATCH_PX, SIGN_FRACTION, classes=info.class_ids)
    predicted = np.asarray(info.class_ids)[predict(net, test.images)]
    return summarise(test.class_ids, predicted, top_confusions)


def summarise(true_ids: Sequence[int] | np.ndarray, predicted_ids: np.ndarray, top: int = 15) -> Evaluation:
    """Accuracy, per-class accuracy and the most frequent confusions of predicted vs true class ids."""
    true = np.asarray(true_ids)
    correct = true == predicted_ids
    per_class = {
        int(c): {"n": int((true == c).sum()), "accuracy": float(correct[true == c].mean())}
        for c in np.unique(true)
    }
    pairs, counts = np.unique(
        np.stack([true[~correct], predicted_ids[~correct]], axis=1), axis=0, return_counts=True
    )
    order = np.argsort(-counts, kind="stable")[:top]
    confused = [
        {"true": int(pairs[i, 0]), "predicted": int(pairs[i, 1]), "count": int(counts[i])} for i in order
    ]
    return Evaluation(
        accuracy=float(correct.mean()) if len(true) else 0.0,
        n=len(true),
        per_class=per_class,
        confused_pairs=confused,
    )
