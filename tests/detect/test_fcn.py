"""The fully convolutional detector equals the patch-wise classifier at every output position."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from detector_fixtures import random_feature_net

from geosigns.cli import COMBINE_CHOICES
from geosigns.detect.colour import COLOUR_DIM
from geosigns.detect.fcn import COMBINE_MODES, DetectorNet, probability_maps, scale_factors
from geosigns.detect.features import FEATURE_DIM, PATCH_PX, STRIDE_PX
from geosigns.detect.forest import ForestConfig, forest_to_arrays, train_forest
from geosigns.train.detector import fit_linear_head, patch_features


def test_cli_offers_every_combine_mode() -> None:
    assert tuple(COMBINE_CHOICES) == COMBINE_MODES


@pytest.mark.parametrize(
    ("combine", "colour"), [(mode, False) for mode in COMBINE_MODES] + [("mean", True), ("forest", True)]
)
def test_fcn_probability_equals_patchwise_classifier(combine: str, colour: bool) -> None:
    rng = np.random.default_rng(0)
    net, _ = random_feature_net()
    image = rng.integers(0, 256, (72, 96, 3), dtype=np.uint8)
    rows = (72 - PATCH_PX) // STRIDE_PX + 1
    cols = (96 - PATCH_PX) // STRIDE_PX + 1
    patches = np.stack(
        [
            image[STRIDE_PX * i : STRIDE_PX * i + PATCH_PX, STRIDE_PX * j : STRIDE_PX * j + PATCH_PX]
            for i in range(rows)
            for j in range(cols)
        ]
    )
    x = patch_features(net, patches, colour)
    assert x.shape[1] == FEATURE_DIM + (COLOUR_DIM if colour else 0)
    score = x @ rng.normal(size=x.shape[1])
    labels = np.digitize(score, np.quantile(score, [1 / 3, 2 / 3]))  # three classes of equal size
    sk = train_forest(x, labels, ForestConfig(n_trees=20))
    forest = forest_to_arrays(sk, n_classes=3)
    head = fit_linear_head(x, labels, 3, 1.0, "balanced", 0)
    detector = DetectorNet(net, forest, head, combine, colour)

    maps = probability_maps(detector, image, [1.0])
    assert maps[0].values.shape == (3, rows, cols)
    fcn = maps[0].values.reshape(3, -1).T

    forest_p = sk.predict_proba(x)
    logits = x @ head.weight.T + head.bias
    head_p = np.exp(logits - logits.max(axis=1, keepdims=True))
    head_p /= head_p.sum(axis=1, keepdims=True)
    want = {
        "forest": forest_p,
        "head": head_p,
        "mean": (forest_p + head_p) / 2,
        "geomean": np.sqrt(forest_p * head_p),
    }[combine]
    # the forest compares features: exact up to feature rounding; the head's logits are summed in another
    # order by the 1×1 convolution than by numpy, hence the looser bound
    assert np.abs(fcn - want).max() <= (1e-5 if combine == "forest" else 1e-4)


def test_fused_features_match_the_feature_network() -> None:
    net, _ = random_feature_net(1)
    image = torch.randn(1, 3, 64, 80)
    detector = DetectorNet(
        net,
        None,
        fit_linear_head(np.eye(128, dtype=np.float32)[:4].repeat(3, 0), np.arange(12) % 2, 2, 1.0, None, 0),
        "head",
    )
    with torch.no_grad():
        assert torch.allclose(detector.features(image), net.features(image), atol=1e-5)


def test_scales_include_upsampling_and_skip_images_smaller_than_a_patch() -> None:
    assert scale_factors(1.5, 3, 1.5) == pytest.approx([1.5, 1.0, 1 / 1.5])
    net, _ = random_feature_net()
    x = np.abs(np.random.default_rng(0).normal(size=(40, 128))).astype(np.float32)
    forest = forest_to_arrays(train_forest(x, np.arange(40) % 2, ForestConfig(n_trees=2)))
    maps = probability_maps(DetectorNet(net, forest, None), np.zeros((40, 50, 3), np.uint8), [2.0, 1.0, 0.5])
    assert [m.values.shape[1:] for m in maps] == [(13, 18), (3, 5)]  # 0.5 → 20×25 px < one patch
    assert maps[0].scale_x == pytest.approx(2.0)
