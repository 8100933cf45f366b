"""Training the window gate (:mod:`geosigns.detect.gate`) on frames with known sign boxes.

A window is a positive when a true sign sits at its centre (within 6 px at that scale) and has about the
size the detector looks for in it (a 24 px sign box, the crop convention, within a factor 1.45: a sign is
then a positive at one or two neighbouring scales). Rendered scenes give such frames for free.

Labels from the truth, not from the detector: a first try distilled the detector's own scores (every
window >= t_min a positive) and failed, because most such windows are the detector's false fires on
background, which a net of 3 % of its size cannot predict (99 % recall passed 73 % of the windows).
On true signs it passes 95 % of the positive windows with 1 % of all windows (benchmarks/speed).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

from geosigns.detect.fcn import resize_image
from geosigns.detect.features import PATCH_PX, SIGN_FRACTION, STRIDE_PX, output_size, preprocess
from geosigns.detect.gate import GATE_CHANNELS, GateNet, WindowGate

log = logging.getLogger(__name__)

CENTRE_TOLERANCE_PX = 6.0
SIZE_TOLERANCE = 1.45


@dataclass(frozen=True)
class GateSample:
    """One image at one pyramid scale and its positive windows."""

    image_rgb: np.ndarray  # (H, W, 3) uint8 at the scale
    positive: np.ndarray  # (H', W') bool on the relu3 grid


@dataclass(frozen=True)
class GateTrainConfig:
    epochs: int = 10
    learning_rate: float = 3e-3
    positive_weight: float = 20.0
    """Positive windows are rare (~0.1 %): weight them up so that the gate learns them."""
    recall: float = 0.98
    """Fraction of held-out positive windows (or a neighbour) the chosen threshold must pass."""
    channels: tuple[int, int, int] = GATE_CHANNELS
    seed: int = 0


def window_labels(
    truth_xyxy: np.ndarray, image_hw: tuple[int, int], scaled_hw: tuple[int, int]
) -> np.ndarray:
    """Positive windows (H', W') of an image scaled to ``scaled_hw`` for true boxes in original pixels."""
    height, width = output_size(scaled_hw[0]), output_size(scaled_hw[1])
    positive = np.zeros((height, width), dtype=bool)
    sy, sx = scaled_hw[0] / image_hw[0], scaled_hw[1] / image_hw[1]
    centre_i = STRIDE_PX * np.arange(height) + PATCH_PX / 2
    centre_j = STRIDE_PX * np.arange(width) + PATCH_PX / 2
    sign_px = SIGN_FRACTION * PATCH_PX
    for x1, y1, x2, y2 in np.asarray(truth_xyxy, dtype=np.float64).reshape(-1, 4):
        side = float(np.sqrt(max(x2 - x1, 0) * sx * max(y2 - y1, 0) * sy))
        if not sign_px / SIZE_TOLERANCE <= side <= sign_px * SIZE_TOLERANCE:
            continue
        rows = np.abs(centre_i - (y1 + y2) / 2 * sy) <= CENTRE_TOLERANCE_PX
        cols = np.abs(centre_j - (x1 + x2) / 2 * sx) <= CENTRE_TOLERANCE_PX
        positive[np.ix_(rows, cols)] = True
    return positive


def gate_samples(image_rgb: np.ndarray, truth_xyxy: np.ndarray, scales: Sequence[float]) -> list[GateSample]:
    """One sample per pyramid scale of a frame with its true sign boxes (original pixels)."""
    out = []
    for scale in scales:
        scaled = resize_image(image_rgb, scale)
        if min(scaled.shape[:2]) < PATCH_PX:
            continue
        labels = window_labels(truth_xyxy, image_rgb.shape[:2], scaled.shape[:2])
        out.append(GateSample(scaled, labels))
    return out


def train_gate(
    train: Sequence[GateSample], held_out: Sequence[GateSample], config: GateTrainConfig = GateTrainConfig()
) -> WindowGate:
    """Fit a gate on ``train``; its threshold passes ``config.recall`` of the positive windows of
    ``held_out``. The metadata says what it passes there."""
    if not train or not held_out:
        raise ValueError("the gate needs training and held-out samples")
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    net = GateNet(config.channels)
    optimiser = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=config.epochs * len(train))
    pos_weight = torch.tensor(config.positive_weight)
    # inputs are normalised per step, not all at once: float32 copies of every scale of a few hundred
    # frames would take several GB
    targets = [torch.from_numpy(s.positive.astype(np.float32)) for s in train]
    net.train()
    for epoch in range(config.epochs):
        total = 0.0
        for index in rng.permutation(len(train)):
            logits = net(preprocess(train[index].image_rgb[None]))[0, 0]
            loss = F.binary_cross_entropy_with_logits(logits, targets[index], pos_weight=pos_weight)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            total += float(loss.detach())
        log.info("gate epoch %d/%d: loss %.4f", epoch + 1, config.epochs, total / len(train))
    net.eval()
    threshold, stats = choose_threshold(net, held_out, config.recall)
    metadata = {"train_samples": len(train), "held_out_samples": len(held_out), **stats, **asdict(config)}
    return WindowGate(net, threshold, metadata)


@torch.no_grad()
def choose_threshold(
    net: GateNet, samples: Sequence[GateSample], recall: float
) -> tuple[float, dict[str, float]]:
    """The highest logit cut passing ``recall`` of the positive windows (a window passes when it or a
    neighbour clears the cut, as in :func:`geosigns.detect.gate.pass_mask`), and what it passes."""
    positives, every = [], []
    for sample in samples:
        logits = net(preprocess(sample.image_rgb[None]))
        best = F.max_pool2d(logits, 3, stride=1, padding=1)[0, 0].numpy()
        positives.append(best[sample.positive])
        every.append(best.ravel())
    pos, all_windows = np.concatenate(positives), np.concatenate(every)
    if len(pos) == 0:
        raise ValueError("the held-out samples have no positive window: give frames with signs")
    threshold = float(np.quantile(pos, 1 - recall, method="lower"))
    return threshold, {
        "held_out_positive_windows": len(pos),
        "held_out_recall": float((pos >= threshold).mean()),
        "held_out_pass_fraction": float((all_windows >= threshold).mean()),
    }
