"""Colour-layout features: a fixed layer whose full-image map equals the per-patch values."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from geosigns.detect.colour import CELL_PX, CELLS, COLOUR_DIM, DARK, ColourCells
from geosigns.detect.features import PATCH_PX, STRIDE_PX, preprocess


def test_full_image_map_equals_each_patch() -> None:
    image = np.random.default_rng(0).integers(0, 256, (1, 72, 100, 3), dtype=np.uint8)
    full = ColourCells()(preprocess(image))
    rows, cols = (72 - PATCH_PX) // STRIDE_PX + 1, (100 - PATCH_PX) // STRIDE_PX + 1
    assert full.shape == (1, COLOUR_DIM, rows, cols)
    for i, j in [(0, 0), (3, 5), (rows - 1, cols - 1)]:
        patch = np.ascontiguousarray(
            image[:, STRIDE_PX * i : STRIDE_PX * i + PATCH_PX, STRIDE_PX * j :][:, :, :PATCH_PX]
        )
        torch.testing.assert_close(ColourCells()(preprocess(patch))[0, :, 0, 0], full[0, :, i, j])


def test_cells_hold_intensity_and_chromaticity_where_the_colour_is() -> None:
    patch = np.full((1, PATCH_PX, PATCH_PX, 3), 255, np.uint8)
    patch[0, :CELL_PX, :CELL_PX] = (255, 255, 0)  # a yellow top-left cell on white
    values = ColourCells()(preprocess(patch))[0, :, 0, 0].reshape(CELLS * CELLS, 3)
    intensity, chroma_r, chroma_g = values[0].tolist()
    assert intensity == pytest.approx(2 / 3, abs=1e-5)
    assert chroma_r == pytest.approx(chroma_g) and chroma_r == pytest.approx(1 / (2 + DARK), abs=1e-5)
    white = values[-1].tolist()
    assert white == pytest.approx([1.0, 1 / (3 + DARK), 1 / (3 + DARK)], abs=1e-5)


def test_black_pixels_have_grey_chromaticity_not_noise() -> None:
    patch = np.zeros((1, PATCH_PX, PATCH_PX, 3), np.uint8)
    patch[0, 0, 0] = (3, 0, 0)  # one nearly black reddish pixel
    values = ColourCells()(preprocess(patch))[0, :, 0, 0]
    assert float(values.abs().max()) < 0.01
