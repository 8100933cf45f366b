"""The window gate: a tiny network that says where the detector is worth running (a two-stage cascade).

On a street frame fewer than 0.2 % of the windows reach a sign score of t_min, yet the exact path runs
CNN^F, the colour cells, the forest and the head on every window of eight scales. The gate is a cascade's
first stage in the manner of Viola & Jones: a network of about 3 % of CNN^F's cost per pixel, trained
(:mod:`geosigns.train.gate`) to say whether a window holds a sign of about the window's size.
Only tiles around the windows it passes go through the detector; every other window is background.
The windows it passes are scored by the same network as without it (to float rounding), so what changes
is a sign window the gate wrongly rejects (recall) and a background window it rejects (fewer false
boxes): both are measured on held-out frames (benchmarks/speed/exactness.md), and ``DetectConfig.gate =
false`` (``geosigns detect --exact``) scores every window.

Geometry: a 4×4 stride-4 convolution turns the image into 4 px cells, and a valid 8×8 receptive field over
those cells (3×3, 3×3 and 4×4 convolutions) makes output (i, j) see exactly the 32×32 window whose
top-left pixel is (4i, 4j): the gate's map has the shape of the relu3 map.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from geosigns.detect.features import PATCH_PX, STRIDE_PX, output_size

GATE_CHANNELS = (16, 32, 32)
TILE_POSITIONS = 16
"""Side of a tile in relu3 positions: CNN^F runs on the (4·16 + 28) px crops of tiles the gate passes.
Smaller tiles waste less on empty windows but repeat more of the 28 px halo (16: ×1.4 the dense cost per
window, the best trade measured in benchmarks/speed)."""
TILE_BATCH = 64
"""Tiles per CNN^F call: bounds memory (conv1 of 64 tiles ≈ 64 MB) while keeping oneDNN busy."""


class GateNet(nn.Module):
    """Normalised image (N, 3, H, W) → gate logits (N, 1, H', W') on the relu3 grid."""

    def __init__(self, channels: Sequence[int] = GATE_CHANNELS) -> None:
        super().__init__()
        c1, c2, c3 = channels
        self.channels = tuple(int(c) for c in channels)
        self.body = nn.Sequential(
            nn.Conv2d(3, c1, STRIDE_PX, stride=STRIDE_PX),
            nn.ReLU(inplace=True),
            nn.Conv2d(c1, c2, 3),
            nn.ReLU(inplace=True),
            nn.Conv2d(c2, c3, 3),
            nn.ReLU(inplace=True),
            nn.Conv2d(c3, 1, PATCH_PX // STRIDE_PX - 4),
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        height, width = output_size(images.shape[2]), output_size(images.shape[3])
        cells = images[
            :, :, : (images.shape[2] // STRIDE_PX) * STRIDE_PX, : (images.shape[3] // STRIDE_PX) * STRIDE_PX
        ]
        out = self.body(cells.contiguous(memory_format=torch.channels_last))
        return out[:, :, :height, :width].contiguous()


@dataclass(frozen=True)
class WindowGate:
    """A trained gate and its cut: windows with logit >= ``threshold`` are scored by the detector."""

    net: GateNet
    threshold: float
    metadata: dict[str, Any] = field(default_factory=dict)
    """How it was trained: frames, target, held-out recall and pass fraction, command, git revision."""

    def to_tensors(self) -> dict[str, torch.Tensor]:
        return {f"gate.{k}": v.detach().cpu().contiguous() for k, v in self.net.state_dict().items()}

    def to_document(self) -> dict[str, Any]:
        return {"threshold": self.threshold, "channels": list(self.net.channels), "metadata": self.metadata}

    @classmethod
    def from_parts(cls, doc: dict[str, Any], tensors: dict[str, torch.Tensor]) -> WindowGate:
        net = GateNet(tuple(int(c) for c in doc["channels"]))
        net.load_state_dict({k[len("gate.") :]: v for k, v in tensors.items() if k.startswith("gate.")})
        return cls(net.eval(), float(doc["threshold"]), dict(doc.get("metadata", {})))


def pass_mask(logits: torch.Tensor, threshold: float) -> np.ndarray:
    """Windows to score (H', W') bool: the gate's passes and their 8 neighbours (a sign fires a cluster
    of neighbouring windows; the margin keeps the cluster's peak when the gate sees only its flank)."""
    passed = (logits >= threshold).float()
    grown = F.max_pool2d(passed.view(1, 1, *passed.shape[-2:]), 3, stride=1, padding=1)
    return grown[0, 0].cpu().numpy().astype(bool)


def tile_origins(mask: np.ndarray, tile: int = TILE_POSITIONS) -> list[tuple[int, int]]:
    """Top-left positions of the tiles covering every True window; tiles at the map's far edges are
    shifted inwards so that every tile has the full size (one batch shape per scale)."""
    height, width = mask.shape
    th, tw = min(tile, height), min(tile, width)
    rows = -(-height // th)
    cols = -(-width // tw)
    padded = np.zeros((rows * th, cols * tw), dtype=bool)
    padded[:height, :width] = mask
    hit = padded.reshape(rows, th, cols, tw).any(axis=(1, 3))
    return [
        (min(r * th, height - th), min(c * tw, width - tw)) for r, c in zip(*np.nonzero(hit), strict=True)
    ]
