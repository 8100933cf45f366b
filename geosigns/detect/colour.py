"""Colour-layout features of 32×32 patches: mean intensity and chromaticity in a 4×4 grid of 8×8 cells.

The feature network was trained on GTSRB classes other than the ones a few-shot detector learns, so its
relu3 features need not separate colours it never had to (yellow of the priority road sign, the solid red
disc of "no entry"). These 48 fixed numbers per patch give the forest and head a cue that does not depend
on the classes CNN^F saw. They are a fixed layer of the fully convolutional network: a per-pixel map, an
8×8 average pool at the network's stride, and 16 shifted views, so the value at relu3 position (i, j)
equals the features of the patch whose top-left pixel is (STRIDE_PX·i, STRIDE_PX·j).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from geosigns.detect.features import MEAN_RGB, PATCH_PX, STD_RGB, STRIDE_PX, output_size

CELLS = 4
"""Cells per patch side."""
CELL_PX = PATCH_PX // CELLS
CHANNELS = ("intensity", "chroma_r", "chroma_g")
COLOUR_DIM = len(CHANNELS) * CELLS * CELLS
DARK = 0.1
"""Added to R+G+B before dividing: chromaticity of near-black pixels is noise, this pulls it to grey."""


class ColourCells(nn.Module):
    """Normalised images (N, 3, H, W) → colour-layout maps (N, COLOUR_DIM, H', W') on the relu3 grid."""

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        mean = torch.tensor(MEAN_RGB, device=images.device).view(1, 3, 1, 1)
        std = torch.tensor(STD_RGB, device=images.device).view(1, 3, 1, 1)
        rgb = (images * std + mean).clamp(0, 1)
        total = rgb.sum(dim=1, keepdim=True)
        per_pixel = torch.cat([total / 3, rgb[:, :2] / (total + DARK)], dim=1)
        pooled = F.avg_pool2d(per_pixel, CELL_PX, stride=STRIDE_PX)
        height, width = output_size(images.shape[2]), output_size(images.shape[3])
        step = CELL_PX // STRIDE_PX
        views = [
            pooled[:, :, step * a : step * a + height, step * b : step * b + width]
            for a in range(CELLS)
            for b in range(CELLS)
        ]
        return torch.cat(views, dim=1)
