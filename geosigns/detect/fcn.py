"""CNN^F and the forest network as one fully convolutional model over images of any size (paper §III-D).

The forest's fully connected input layer becomes a gather: output position (i, j) of the relu3 map is the
feature vector of the 32×32 patch at pixel (STRIDE_PX·i, STRIDE_PX·j), and each split neuron reads its one
feature at that position. A linear head (multinomial logistic regression on the same features) is the
1×1 convolution beside the forest. Images are processed at several scales; scales above 1 upsample the
image so that signs smaller than a patch still fill one.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from geosigns.detect.colour import COLOUR_DIM, ColourCells
from geosigns.detect.features import FEATURE_DIM, PATCH_PX, STRIDE_PX, FeatureNet, output_size, preprocess
from geosigns.detect.forest import ForestArrays, ForestNet
from geosigns.detect.gate import TILE_BATCH, TILE_POSITIONS, WindowGate, pass_mask, tile_origins

log = logging.getLogger(__name__)

COMBINE_MODES = ("forest", "head", "mean", "geomean")
"""How class probabilities are formed: the paper's forest alone, the linear head alone, their mean, or
their geometric mean √(p_forest · p_head), which needs both to agree: the softmax head is confidently
wrong on background far from its training data, where the forest is not."""


@dataclass(frozen=True)
class LinearHead:
    """Softmax classifier on patch features: probabilities = softmax(weight @ f + bias)."""

    weight: np.ndarray  # (C, D) float32
    bias: np.ndarray  # (C,) float32


def feature_dim(colour: bool) -> int:
    """Channels of :class:`FcnFeatures`' output: the length of the vector the forest and head read."""
    return FEATURE_DIM + (COLOUR_DIM if colour else 0)


class FcnFeatures(nn.Module):
    """CNN^F up to relu3 with each batch norm folded into its convolution: in eval mode the same function
    to float rounding, about twice as fast on a CPU. Used for training patches and full images alike.
    With ``colour`` the colour-layout channels (:mod:`geosigns.detect.colour`) follow the relu3 ones."""

    def __init__(self, feature_net: FeatureNet, colour: bool = False) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for module in feature_net.eval().body:
            if isinstance(module, nn.BatchNorm2d) and layers and isinstance(layers[-1], nn.Conv2d):
                layers[-1] = fuse_conv_bn_eval(layers[-1], module)
            else:
                layers.append(module)
        self.body = nn.Sequential(*layers).eval()
        self.colour = ColourCells() if colour else None

    @torch.no_grad()
    def forward(self, images: torch.Tensor, timings: Timings | None = None) -> torch.Tensor:
        """Feature maps (N, D, H', W') of normalised images (N, 3, H, W): relu3 (+ colour layout)."""
        with _timed(timings, "cnn"):
            out = self.body(images.contiguous(memory_format=torch.channels_last)).contiguous()
        if self.colour is None:
            return out
        with _timed(timings, "colour"):
            return torch.cat([out, self.colour(images)], dim=1)


def scale_factors(first_scale: float, n_scales: int, factor: float) -> list[float]:
    """Image scales s_k = first_scale / factor**k (paper: s_0 = 1, 8 scales, factor 1.3)."""
    return [first_scale / factor**k for k in range(n_scales)]


@dataclass(frozen=True)
class Floor:
    """What the boxes can use: scores of at least ``t_min`` in the ``sign_columns`` (candidates)."""

    t_min: float
    sign_columns: tuple[int, ...]


def forest_need(
    head: np.ndarray | None, combine: str, floor: Floor, n_rows: int, n_classes: int
) -> np.ndarray:
    """(P, C): the forest probability each window would need in each class to reach t_min once combined
    with the head's (P, C); +inf where it cannot (non-sign columns, or a geometric mean with p_head 0)."""
    need = np.full((1 if head is None else n_rows, n_classes), np.inf, dtype=np.float32)
    columns = list(floor.sign_columns)
    if combine == "forest" or head is None:
        need[:, columns] = floor.t_min
    elif combine == "mean":  # (f + h) / 2 >= t  <=>  f >= 2t - h
        need[:, columns] = 2 * floor.t_min - head[:, columns]
    elif combine == "geomean":  # sqrt(f h) >= t  <=>  f >= t² / h
        with np.errstate(divide="ignore"):
            need[:, columns] = floor.t_min**2 / head[:, columns]
    else:
        raise ValueError(f"combine {combine!r} has no forest")
    return np.broadcast_to(need, (n_rows, n_classes))


def combine_probabilities(forest: torch.Tensor, head: torch.Tensor, combine: str) -> torch.Tensor:
    """The "mean" or "geomean" of forest and head probability maps of the same shape."""
    if combine == "mean":
        return (forest + head) / 2
    if combine == "geomean":
        return torch.sqrt(forest * head)
    raise ValueError(f"combine {combine!r} has no forest+head rule")


class DetectorNet(nn.Module):
    """Image (1, 3, H, W), normalised → class probability map (C, H', W') of every 32×32 window."""

    def __init__(
        self,
        feature_net: FeatureNet,
        forest: ForestArrays | None,
        head: LinearHead | None,
        combine: str = "forest",
        colour: bool = False,
        gate: WindowGate | None = None,
        background_column: int = 0,
    ) -> None:
        super().__init__()
        if combine not in COMBINE_MODES:
            raise ValueError(f"combine must be one of {COMBINE_MODES}, not {combine!r}")
        if combine != "head" and forest is None:
            raise ValueError(f"combine={combine!r} needs a forest")
        if combine != "forest" and head is None:
            raise ValueError(f"combine={combine!r} needs a linear head")
        self.feature_net = feature_net
        self.features = FcnFeatures(feature_net, colour)
        self.forest = ForestNet(forest) if forest is not None else None
        self.head: nn.Conv2d | None = None
        if head is not None:
            n_classes, dim = head.weight.shape
            self.head = nn.Conv2d(dim, n_classes, 1)
            with torch.no_grad():
                self.head.weight.copy_(torch.from_numpy(head.weight).view(n_classes, dim, 1, 1))
                bias = self.head.bias
                assert bias is not None
                bias.copy_(torch.from_numpy(head.bias))
        self.combine = combine
        self.gate = gate.net if gate is not None else None
        self.gate_threshold = gate.threshold if gate is not None else float("inf")
        self.background_column = background_column
        """Where the windows the gate rejects put their probability 1 (background)."""

    def classify_features(
        self, feature_map: torch.Tensor, timings: Timings | None = None, floor: Floor | None = None
    ) -> torch.Tensor:
        """Probabilities (C, H', W') from one feature map (D, H', W') of :class:`FcnFeatures`.

        With a ``floor``, windows whose every sign class is sure to score below t_min are scored by a
        forest that stops early (:meth:`ForestNet.predict_rows`): their values are then only known to
        be below t_min, while every window that can reach t_min is exact. Boxes are unchanged."""
        dim, height, width = feature_map.shape
        head = None
        if self.combine != "forest":
            assert self.head is not None
            with _timed(timings, "head"):
                head = torch.softmax(self.head(feature_map[None])[0], dim=0)
        if self.combine == "head":
            assert head is not None
            return head
        assert self.forest is not None
        with _timed(timings, "forest"):
            rows = feature_map.reshape(dim, -1).T.cpu().numpy()
            need = None
            if floor is not None:
                head_rows = None if head is None else head.reshape(len(head), -1).T.cpu().numpy()
                need = forest_need(head_rows, self.combine, floor, len(rows), self.forest.forest.n_classes)
            forest = torch.from_numpy(self.forest.predict_rows(rows, need)).to(feature_map.device)
            forest = forest.T.reshape(-1, height, width)
        if head is None:
            return forest
        return combine_probabilities(forest, head, self.combine)

    def classify_rows(
        self, rows: torch.Tensor, timings: Timings | None = None, floor: Floor | None = None
    ) -> torch.Tensor:
        """Probabilities (M, C) of feature vectors (M, D): :meth:`classify_features` for a list of windows."""
        columns = rows.T.reshape(rows.shape[1], 1, -1)  # (D, 1, M): a one-row feature map
        return self.classify_features(columns, timings, floor)[:, 0, :].T

    @torch.no_grad()
    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.classify_features(self.features(image)[0])


Timings = dict[str, float]
"""Seconds per step (resize, gate, cnn, colour, forest, head, boxes), summed over scales."""


@contextmanager
def _timed(timings: Timings | None, step: str) -> Iterator[None]:
    if timings is None:
        yield
        return
    started = time.perf_counter()
    try:
        yield
    finally:
        timings[step] = timings.get(step, 0.0) + time.perf_counter() - started


def resize_image(image_rgb: np.ndarray, scale: float) -> np.ndarray:
    """Scale an image (area averaging when shrinking, bilinear when enlarging)."""
    height, width = image_rgb.shape[:2]
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    return cv2.resize(image_rgb, size, interpolation=interpolation)


@dataclass(frozen=True)
class ScaleMap:
    """A map over window positions at one scale; ``scale_x``/``scale_y`` are the exact resize ratios used."""

    values: np.ndarray  # (channels, H', W') float32: relu3 features or class probabilities
    scale_x: float
    scale_y: float


def _scaled_inputs(
    image_rgb: np.ndarray, scales: list[float], device: torch.device, timings: Timings | None
) -> Iterator[tuple[torch.Tensor, float, float]]:
    """The normalised image at each scale (scales whose image is under a patch are skipped)."""
    height, width = image_rgb.shape[:2]
    for scale in scales:
        with _timed(timings, "resize"):
            scaled = resize_image(image_rgb, scale)
            if min(scaled.shape[:2]) < PATCH_PX:
                continue
            tensor = preprocess(scaled[None]).to(device)
        yield tensor, scaled.shape[1] / width, scaled.shape[0] / height


def _device(module: nn.Module) -> torch.device:
    return next(module.parameters()).device


def feature_maps(features: FcnFeatures, image_rgb: np.ndarray, scales: list[float]) -> list[ScaleMap]:
    """relu3 maps of one uint8 RGB image at each scale (scales whose image is under a patch are skipped)."""
    return [
        ScaleMap(features(tensor)[0].cpu().numpy(), scale_x, scale_y)
        for tensor, scale_x, scale_y in _scaled_inputs(image_rgb, scales, _device(features), None)
    ]


@torch.no_grad()
def probability_maps(
    net: DetectorNet,
    image_rgb: np.ndarray,
    scales: list[float],
    timings: Timings | None = None,
    floor: Floor | None = None,
    use_gate: bool = True,
) -> list[ScaleMap]:
    """Class probability maps of one uint8 RGB image (H, W, 3) at each scale; with a ``floor`` only the
    values that can reach its t_min are exact (see :meth:`DetectorNet.classify_features`). With the
    model's gate and ``use_gate``, only the windows the gate passes are scored (:mod:`gate`)."""
    out = []
    gated = use_gate and net.gate is not None
    for tensor, scale_x, scale_y in _scaled_inputs(image_rgb, scales, _device(net.features), timings):
        if gated:
            probs = _gated_probabilities(net, tensor, timings, floor)
        else:
            probs = net.classify_features(net.features(tensor, timings)[0], timings, floor).cpu().numpy()
        out.append(ScaleMap(probs, scale_x, scale_y))
    return out


def _gated_probabilities(
    net: DetectorNet, image: torch.Tensor, timings: Timings | None, floor: Floor | None
) -> np.ndarray:
    """Probabilities (C, H', W') where only the gate's windows are scored, tile by tile."""
    assert net.gate is not None
    height, width = output_size(image.shape[2]), output_size(image.shape[3])
    with _timed(timings, "gate"):
        mask = pass_mask(net.gate(image)[0, 0], net.gate_threshold)
        origins = tile_origins(mask)
    probs = np.zeros((_n_classes(net), height, width), dtype=np.float32)
    probs[net.background_column] = 1.0
    th, tw = min(TILE_POSITIONS, height), min(TILE_POSITIONS, width)
    crop_h, crop_w = STRIDE_PX * (th - 1) + PATCH_PX, STRIDE_PX * (tw - 1) + PATCH_PX
    for b in range(0, len(origins), TILE_BATCH):
        batch = origins[b : b + TILE_BATCH]
        crops = torch.cat([_crop(image, STRIDE_PX * i, STRIDE_PX * j, crop_h, crop_w) for i, j in batch])
        feats = net.features(crops, timings)  # (N, D, th, tw)
        keep = np.stack([mask[i : i + th, j : j + tw] for i, j in batch])  # (N, th, tw)
        rows = feats.permute(0, 2, 3, 1)[torch.from_numpy(keep).to(feats.device)]  # (M, D)
        scored = net.classify_rows(rows, timings, floor).cpu().numpy()  # (M, C)
        n, ii, jj = np.nonzero(keep)
        origin = np.asarray(batch)
        probs[:, origin[n, 0] + ii, origin[n, 1] + jj] = scored.T
    return probs


def _crop(image: torch.Tensor, top: int, left: int, height: int, width: int) -> torch.Tensor:
    return image[:, :, top : top + height, left : left + width]


def _n_classes(net: DetectorNet) -> int:
    if net.forest is not None:
        return net.forest.forest.n_classes
    assert net.head is not None
    return int(net.head.weight.shape[0])
