"""Shared fixtures for the detector tests: a random but non-trivial feature network and tiny forests."""

from __future__ import annotations

import numpy as np
import torch

from geosigns.catalogue import Catalogue, SignClass
from geosigns.detect.fcn import LinearHead, feature_dim
from geosigns.detect.features import FeatureNet, FeatureNetInfo
from geosigns.detect.model import DetectorModel
from geosigns.detect.refine import BoxRegressor

torch.set_num_threads(1)


def random_feature_net(seed: int = 0) -> tuple[FeatureNet, FeatureNetInfo]:
    """A FeatureNet with random weights and batch-norm statistics (so the BN folding is exercised)."""
    torch.manual_seed(seed)
    net = FeatureNet(n_classes=3)
    with torch.no_grad():
        for module in net.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.2, 0.2)
                module.running_var.uniform_(0.5, 2.0)
                module.weight.uniform_(0.5, 1.5)
                module.bias.uniform_(-0.1, 0.1)
    return net.eval(), FeatureNetInfo(class_ids=(0, 1, 2), metadata={"command": "random test net"})


def tiny_catalogue() -> Catalogue:
    return Catalogue(
        (
            SignClass(code="DE:237", name="Radweg", width_mm=600, height_mm=600),
            SignClass(code="DE:240", name="Geh- und Radweg", width_mm=600, height_mm=600, parts=("DE:237",)),
        )
    )


def coloured_patches(n: int, colour: tuple[int, int, int], rng: np.random.Generator) -> np.ndarray:
    """n noisy 32×32 patches with a disc of the given colour: easy, separable toy 'signs'."""
    yy, xx = np.mgrid[:32, :32]
    disc = (yy - 15.5) ** 2 + (xx - 15.5) ** 2 < 12**2
    out = rng.integers(60, 120, (n, 32, 32, 3)).astype(np.uint8)
    out[:, disc] = np.clip(np.array(colour) + rng.integers(-20, 20, (n, 1, 3)), 0, 255).astype(np.uint8)
    return out


def head_model(regressor: BoxRegressor | None = None) -> DetectorModel:
    """A detector of the tiny catalogue on the random feature net, with a zero linear head (every window
    scores alike): enough for what reads features, e.g. the box regression."""
    net, info = random_feature_net()
    head = LinearHead(np.zeros((3, feature_dim(False)), np.float32), np.zeros(3, np.float32))
    return DetectorModel(
        feature_net=net,
        feature_info=info,
        classes=("background", "DE:237", "DE:240"),
        catalogue=tiny_catalogue(),
        forest=None,
        head=head,
        combine="head",
        box_regressor=regressor,
    )
