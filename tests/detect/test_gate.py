"""The window gate: its map is the relu3 grid, tiles cover its passes, gated windows score as exact ones."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from detector_fixtures import random_feature_net, tiny_catalogue

from geosigns.config import DetectConfig
from geosigns.detect.detector import detect_image
from geosigns.detect.fcn import DetectorNet, Floor, LinearHead, probability_maps, resize_image
from geosigns.detect.features import output_size, preprocess
from geosigns.detect.forest import ForestConfig, forest_to_arrays, train_forest
from geosigns.detect.gate import TILE_POSITIONS, GateNet, WindowGate, pass_mask, tile_origins
from geosigns.detect.model import DetectorModel, load_model, save_model
from geosigns.train.detector import fit_linear_head, patch_features
from geosigns.train.gate import GateSample, GateTrainConfig, train_gate, window_labels


@pytest.mark.parametrize(("height", "width"), [(32, 32), (40, 50), (101, 77), (250, 333)])
def test_gate_map_is_the_relu3_grid(height: int, width: int) -> None:
    logits = GateNet()(torch.zeros(1, 3, height, width))
    assert logits.shape == (1, 1, output_size(height), output_size(width))


def test_gate_output_sees_exactly_its_window() -> None:
    """Changing a pixel outside window (i, j) leaves logit (i, j) unchanged; inside it changes it."""
    torch.manual_seed(0)
    net = GateNet().eval()
    image = torch.rand(1, 3, 96, 96)
    base = net(image)[0, 0]
    inside, outside = image.clone(), image.clone()
    inside[0, :, 8 * 4 + 31, 8 * 4] += 1.0  # bottom-left pixel of window (8, 8)
    outside[0, :, 8 * 4 + 32, 8 * 4] += 1.0  # one row below it
    assert net(inside)[0, 0, 8, 8] != base[8, 8]
    assert net(outside)[0, 0, 8, 8] == base[8, 8]


def test_tiles_cover_every_pass_with_full_size_tiles() -> None:
    rng = np.random.default_rng(0)
    mask = rng.random((53, 70)) < 0.01
    origins = tile_origins(mask)
    covered = np.zeros_like(mask)
    for i, j in origins:
        assert 0 <= i <= 53 - TILE_POSITIONS and 0 <= j <= 70 - TILE_POSITIONS
        covered[i : i + TILE_POSITIONS, j : j + TILE_POSITIONS] = True
    assert covered[mask].all()
    assert len(origins) <= mask.sum()
    assert tile_origins(np.zeros((5, 9), dtype=bool)) == []
    assert tile_origins(np.ones((5, 9), dtype=bool)) == [(0, 0)]  # a map smaller than a tile: one tile


def _detector(colour: bool = True, combine: str = "mean") -> tuple[DetectorNet, np.ndarray]:
    rng = np.random.default_rng(0)
    net, _ = random_feature_net()
    image = rng.integers(0, 256, (130, 170, 3), dtype=np.uint8)
    patches = rng.integers(0, 256, (300, 32, 32, 3), dtype=np.uint8)
    x = patch_features(net, patches, colour)
    labels = np.digitize(x @ rng.normal(size=x.shape[1]), [-0.5, 0.5])
    forest = forest_to_arrays(train_forest(x, labels, ForestConfig(n_trees=15)), n_classes=3)
    head = fit_linear_head(x, labels, 3, 1.0, "balanced", 0)
    return DetectorNet(net, forest, head, combine, colour), image


def _gate(threshold: float) -> WindowGate:
    torch.manual_seed(1)
    return WindowGate(GateNet().eval(), threshold, {})


def _with_gate(net: DetectorNet, gate: WindowGate) -> DetectorNet:
    """The same detector (colour cells on) behind a gate; column 2 takes the rejected windows."""
    forest = net.forest.forest if net.forest else None
    return DetectorNet(net.feature_net, forest, _head_of(net), net.combine, True, gate, background_column=2)


@pytest.mark.parametrize("combine", ["mean", "forest", "geomean"])
def test_gated_windows_score_like_the_exact_path(combine: str) -> None:
    exact_net, image = _detector(combine=combine)
    gate = _gate(0.0)
    net = _with_gate(exact_net, gate)
    scales = [1.3, 1.0, 0.6]
    exact = probability_maps(exact_net, image, scales)
    gated = probability_maps(net, image, scales)
    with torch.no_grad():
        masks = [pass_mask(gate.net(preprocess(resize_image(image, s)[None]))[0, 0], 0.0) for s in scales]
    assert any(m.any() for m in masks) and not all(m.all() for m in masks)
    for e, g, mask in zip(exact, gated, masks, strict=True):
        assert g.values.shape == e.values.shape
        np.testing.assert_allclose(g.values[:, mask], e.values[:, mask], atol=1e-5)
        assert (g.values[:2, ~mask] == 0).all() and (g.values[2, ~mask] == 1).all()
    everything = _with_gate(exact_net, _gate(-np.inf))
    for e, g in zip(exact, probability_maps(everything, image, scales), strict=True):
        np.testing.assert_allclose(g.values, e.values, atol=1e-5)


def _head_of(net: DetectorNet) -> LinearHead:
    assert net.head is not None
    weight = net.head.weight.detach().numpy()[:, :, 0, 0]
    bias = net.head.bias.detach().numpy() if net.head.bias is not None else np.zeros(len(weight))
    return LinearHead(weight.astype(np.float32), bias.astype(np.float32))


def _model(net: DetectorNet, **fields: Any) -> DetectorModel:
    """The detector ``net`` as a model file's record (two classes + background, mean of forest and head)."""
    return DetectorModel(
        feature_net=net.feature_net,
        feature_info=random_feature_net()[1],
        classes=("DE:237", "DE:240", "background"),
        catalogue=tiny_catalogue(),
        forest=net.forest.forest if net.forest else None,
        head=_head_of(net),
        combine="mean",
        colour_cells=True,
        **fields,
    )


def test_the_early_stopping_forest_leaves_every_candidate_unchanged() -> None:
    net, image = _detector()
    floor = Floor(0.2, (0, 1))
    exact = probability_maps(net, image, [1.0])[0].values
    fast = probability_maps(net, image, [1.0], floor=floor)[0].values
    reach = exact[:2] >= 0.2
    assert reach.any() and (~reach).any()
    np.testing.assert_array_equal(fast[:2][reach], exact[:2][reach])
    assert (fast[:2][~reach] < 0.2).all()


def test_model_file_keeps_the_gate_and_detect_can_skip_it(tmp_path: Path) -> None:
    net, image = _detector()
    model = _model(net, thresholds={"DE:237": 0.3, "DE:240": 0.3})
    gate = WindowGate(_gate(0.5).net, 0.5, {"command": "test"})
    save_model(replace(model, gate=gate), tmp_path / "gated")
    save_model(model, tmp_path / "plain")
    loaded = load_model(tmp_path / "gated")
    assert loaded.gate is not None and loaded.gate.threshold == 0.5
    assert loaded.gate.metadata == {"command": "test"}
    for a, b in zip(loaded.gate.net.state_dict().values(), gate.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert load_model(tmp_path / "plain").gate is None
    cfg = DetectConfig(t_min=0.05)
    exact = detect_image(load_model(tmp_path / "plain"), image, cfg, apply_thresholds=False)
    ungated = detect_image(loaded, image, replace(cfg, gate=False), apply_thresholds=False)
    np.testing.assert_array_equal(ungated.xyxy, exact.xyxy)
    np.testing.assert_array_equal(ungated.scores, exact.scores)


def test_window_labels_mark_the_windows_centred_on_a_sign_of_their_size() -> None:
    box = np.array([[48.0, 38.0, 72.0, 62.0]])  # 24 px, centre (60, 50)
    labels = window_labels(box, (120, 160), (120, 160))
    rows, cols = np.nonzero(labels)
    assert set(rows) == {7, 8, 9, 10} and set(cols) == {10, 11, 12}  # centres 4i + 16 within 6 px
    assert not window_labels(np.array([[0.0, 0.0, 100.0, 100.0]]), (120, 160), (120, 160)).any()
    half = window_labels(np.array([[96.0, 76.0, 144.0, 124.0]]), (240, 320), (120, 160))  # 48 px at scale 0.5
    assert half.any()


def test_a_trained_gate_passes_signs_and_rejects_plain_background() -> None:
    rng = np.random.default_rng(0)

    def sample() -> GateSample:
        image = rng.integers(80, 110, (96, 128, 3), dtype=np.uint8)
        boxes = []
        for _ in range(2):
            y, x = int(rng.integers(4, 60)), int(rng.integers(4, 90))
            image[y : y + 24, x : x + 24] = (230, 20, 20)
            boxes.append([x, y, x + 24, y + 24])
        return GateSample(image, window_labels(np.array(boxes, float), (96, 128), (96, 128)))

    train = [sample() for _ in range(24)]
    held = [sample() for _ in range(8)]
    gate = train_gate(train, held, GateTrainConfig(epochs=6, recall=0.95))
    # the cut is chosen on `held` to pass 95 % of its signs: only frames it never saw measure the gate
    # (trained: 0.96 of the sign windows, 5 % of all; untrained, learning rate 0: 81 % of all)
    passed_signs, passed = [], []
    with torch.no_grad():
        for fresh in [sample() for _ in range(8)]:
            mask = pass_mask(gate.net(preprocess(fresh.image_rgb[None])), gate.threshold)
            passed_signs.append(mask[fresh.positive])
            passed.append(mask.ravel())
    assert np.concatenate(passed_signs).mean() >= 0.9
    assert np.concatenate(passed).mean() < 0.15
    assert gate.metadata["held_out_pass_fraction"] < 0.15


def test_a_model_file_whose_gate_does_not_fit_its_weights_is_a_clear_error(tmp_path: Path) -> None:
    import json

    from safetensors.torch import load_file, safe_open, save_file

    from geosigns.errors import ModelFileError

    net, _ = _detector()
    model = _model(net, gate=_gate(0.0))
    path = save_model(model, tmp_path / "m.safetensors")
    with safe_open(str(path), framework="pt") as handle:
        header = dict(handle.metadata())
    doc = json.loads(header["model"])
    doc["gate"]["channels"] = [8, 16, 16]
    header["model"] = json.dumps(doc)
    save_file(load_file(str(path)), str(path), metadata=header)
    with pytest.raises(ModelFileError, match="damaged geosigns detector model"):
        load_model(path)
