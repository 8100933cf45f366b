"""The feature net: fully convolutional equivalence, preprocessing and model files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from geosigns.detect.features import (
    FEATURE_DIM,
    PATCH_PX,
    STRIDE_PX,
    FeatureNet,
    FeatureNetInfo,
    load_feature_net,
    output_size,
    preprocess,
    save_feature_net,
)
from geosigns.errors import ModelFileError

torch.set_num_threads(1)


def _random_net(n_classes: int = 5, seed: int = 0) -> FeatureNet:
    """A net with non-trivial batch-norm statistics, as after training, in eval mode."""
    torch.manual_seed(seed)
    net = FeatureNet(n_classes)
    for module in net.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            assert module.running_mean is not None and module.running_var is not None
            module.running_mean.uniform_(-0.2, 0.2)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.uniform_(-0.1, 0.1)
    return net.eval()


def test_patch_feature_equals_window_of_full_image_map() -> None:
    net = _random_net()
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, size=(1, PATCH_PX + 4 * STRIDE_PX + 3, PATCH_PX + 7 * STRIDE_PX, 3))
    x = preprocess(image.astype(np.uint8))
    with torch.no_grad():
        full = net.features(x)
        assert full.shape == (1, FEATURE_DIM, output_size(x.shape[2]), output_size(x.shape[3]))
        assert full.shape[2:] == (5, 8)
        rows, cols = np.meshgrid(np.arange(full.shape[2]), np.arange(full.shape[3]), indexing="ij")
        y0s, x0s = STRIDE_PX * rows.ravel(), STRIDE_PX * cols.ravel()
        patches = torch.cat(
            [x[:, :, y : y + PATCH_PX, c : c + PATCH_PX] for y, c in zip(y0s, x0s, strict=True)]
        )
        patch_features = net.features(patches)
    assert patch_features.shape == (len(y0s), FEATURE_DIM, 1, 1)
    expected = full[0, :, rows.ravel(), cols.ravel()].T
    assert float(patch_features[:, :, 0, 0].abs().max()) > 0.1  # features are not all zero
    torch.testing.assert_close(patch_features[:, :, 0, 0], expected, atol=1e-5, rtol=1e-5)


def test_every_input_pixel_of_a_patch_matters() -> None:
    """The receptive field is the whole 32×32 patch, so boxes derived from windows are centred on it."""
    net = _random_net()
    x = torch.zeros(1, 3, PATCH_PX, PATCH_PX, requires_grad=True)
    net.features(x).sum().backward()
    assert x.grad is not None
    touched = x.grad.abs().sum(dim=1)[0] > 0
    assert bool(touched[0, 0]) and bool(touched[-1, -1]) and bool(touched[0, -1]) and bool(touched[-1, 0])


def test_preprocess_normalises_and_checks_input() -> None:
    images = np.zeros((2, 32, 40, 3), dtype=np.uint8)
    images[..., 0] = 255
    x = preprocess(images)
    assert x.shape == (2, 3, 32, 40) and x.dtype == torch.float32
    assert float(x[0, 0, 0, 0]) == pytest.approx(2.0)
    assert float(x[0, 1, 0, 0]) == pytest.approx(-2.0)
    with pytest.raises(ValueError, match="uint8"):
        preprocess(images.astype(np.float32))
    with pytest.raises(ValueError, match="uint8"):
        preprocess(images[0])


def test_model_file_round_trip(tmp_path: Path) -> None:
    net = _random_net(n_classes=3)
    info = FeatureNetInfo(class_ids=(4, 7, 9), metadata={"epochs": 2, "test": {"accuracy": 0.5}})
    path = tmp_path / "m.safetensors"
    save_feature_net(net, info, path)
    loaded, loaded_info = load_feature_net(path)
    assert loaded_info == info
    assert not loaded.training
    x = torch.randn(2, 3, 36, 40)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), net(x))
        torch.testing.assert_close(loaded.features(x), net.features(x))


def test_save_refuses_mismatched_class_ids(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="class ids"):
        save_feature_net(
            _random_net(n_classes=3), FeatureNetInfo(class_ids=(1, 2)), tmp_path / "m.safetensors"
        )


@pytest.mark.parametrize("content", [b"", b"not a model at all", b"\x80\x04\x95pickle"])
def test_not_a_model_file_is_a_model_file_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.safetensors"
    path.write_bytes(content)
    with pytest.raises(ModelFileError, match="not a safetensors model"):
        load_feature_net(path)


def test_foreign_safetensors_file_is_a_model_file_error(tmp_path: Path) -> None:
    path = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(2)}, str(path), metadata={"format": "something-else"})
    with pytest.raises(ModelFileError, match="not a geosigns feature network"):
        load_feature_net(path)


def test_damaged_model_file_is_a_model_file_error(tmp_path: Path) -> None:
    path = tmp_path / "m.safetensors"
    save_feature_net(_random_net(n_classes=2), FeatureNetInfo(class_ids=(1, 2)), path)
    with safe_open(str(path), framework="pt") as handle:
        meta = handle.metadata()
        tensors = {k: handle.get_tensor(k) for k in handle.keys()}  # noqa: SIM118
    meta["info"] = meta["info"].replace("[1, 2]", "[1, 2, 3]")  # 3 classes, weights for 2
    save_file(tensors, str(path), metadata=meta)
    with pytest.raises(ModelFileError, match="damaged"):
        load_feature_net(path)


def test_missing_model_file_is_a_model_file_error(tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="does not exist"):
        load_feature_net(tmp_path / "absent.safetensors")
