"""The feature net: fully convolutional equivalence, preprocessing and model files."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from gtsrb_fixtures import make_kaggle
from safetensors import safe_open
from safetensors.torch import save_file

from geosigns.cli import cli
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
from geosigns.detect.train_features import (
    CANVAS_PX,
    TrainConfig,
    augment,
    cutout,
    evaluate_feature_net,
    summarise,
    train_feature_net,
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


def _tiny_config(**changes: object) -> TrainConfig:
    return dataclasses.replace(TrainConfig(epochs=1, batch_size=8, n_threads=1), **changes)  # type: ignore[arg-type]


def test_one_epoch_training_writes_a_loadable_model(tmp_path: Path) -> None:
    root = make_kaggle(tmp_path / "gtsrb", classes=(0, 3, 7), per_class=3)
    net, info = train_feature_net(root, _tiny_config(exclude_classes=(3,)), command="geosigns train features")
    assert info.class_ids == (0, 7)
    meta = info.metadata
    assert meta["command"] == "geosigns train features" and meta["epochs"] == 1 and meta["seed"] == 0
    assert meta["data"]["train_images"] == 6 and meta["test"]["n"] == 2
    assert 0.0 <= meta["test"]["accuracy"] <= 1.0 and meta["git_revision"]
    save_feature_net(net, info, tmp_path / "m.safetensors")
    assert load_feature_net(tmp_path / "m.safetensors")[1] == info


def test_training_is_reproducible_and_learns_tiny_classes(tmp_path: Path) -> None:
    root = make_kaggle(tmp_path / "gtsrb", classes=(0, 1), per_class=8)
    cfg = _tiny_config(epochs=8, max_lr=0.05)
    net_a, info_a = train_feature_net(root, cfg)
    net_b, _ = train_feature_net(root, cfg)
    for a, b in zip(net_a.state_dict().values(), net_b.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)
    assert info_a.metadata["test"]["accuracy"] == 1.0
    evaluation = evaluate_feature_net(net_a, info_a, root, n_threads=1)
    assert evaluation.n == 2 and evaluation.per_class == {
        0: {"n": 1, "accuracy": 1.0},
        1: {"n": 1, "accuracy": 1.0},
    }


def test_summary_counts_confused_pairs() -> None:
    result = summarise(np.array([1, 1, 1, 2, 2, 5]), np.array([1, 2, 2, 1, 2, 5]))
    assert result.n == 6 and result.accuracy == pytest.approx(3 / 6)
    assert result.confused_pairs == [
        {"true": 1, "predicted": 2, "count": 2},
        {"true": 2, "predicted": 1, "count": 1},
    ]
    assert result.per_class[1] == {"n": 3, "accuracy": pytest.approx(1 / 3)}


def test_augmentation_keeps_shape_range_and_seed() -> None:
    canvases = torch.randint(0, 256, (5, 3, CANVAS_PX, CANVAS_PX), dtype=torch.uint8)
    cfg = TrainConfig()
    a = augment(canvases, cfg, torch.Generator().manual_seed(3))
    b = augment(canvases, cfg, torch.Generator().manual_seed(3))
    assert a.shape == (5, 3, PATCH_PX, PATCH_PX)
    torch.testing.assert_close(a, b)
    assert float(a.min()) >= -2.0 - 1e-6 and float(a.max()) <= 2.0 + 1e-6  # [0, 1] normalised by 0.5 / 0.25


def test_cutout_covers_one_square_with_the_patch_mean() -> None:
    x = torch.rand(64, 3, PATCH_PX, PATCH_PX)
    cfg = TrainConfig(p_cutout=0.5, cutout_px_range=(8, 8))
    out = cutout(x.clone(), cfg, torch.Generator().manual_seed(0))
    changed = (out != x).any(dim=1)  # (N, H, W) pixels that were covered
    covered = changed.flatten(1).sum(dim=1)
    hit = covered > 0
    assert 15 < int(hit.sum()) < 49  # about half of the 64 patches
    assert set(covered[hit].tolist()) <= set(range(1, 65)) and int(covered.max()) == 64  # one 8×8 square
    for i in torch.nonzero(hit).flatten().tolist():
        rows, cols = torch.nonzero(changed[i], as_tuple=True)
        assert int(rows.max() - rows.min()) <= 7 and int(cols.max() - cols.min()) <= 7
        mean = x[i].mean(dim=(1, 2))
        torch.testing.assert_close(out[i][:, rows[0], cols[0]], mean)


def test_cli_train_and_evaluate(tmp_path: Path) -> None:
    root = make_kaggle(tmp_path / "gtsrb", classes=(0, 3), per_class=2)
    out = tmp_path / "m.safetensors"
    runner = CliRunner()
    args = ["train", "features", "--gtsrb", str(root), "--epochs", "1", "--threads", "1", "-o", str(out)]
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert "2 classes, test accuracy" in result.output and out.is_file()
    again = runner.invoke(cli, args)
    assert again.exit_code == 1 and "exists; pass --force" in again.output
    result = runner.invoke(
        cli, ["evaluate", "features", "--gtsrb", str(root), "--model", str(out), "--format", "json"]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["n"] == 2 and set(report["per_class"]) == {"0", "3"} and 0.0 <= report["accuracy"] <= 1.0


def test_cli_reports_bad_inputs_in_one_line(tmp_path: Path) -> None:
    runner = CliRunner()
    root = make_kaggle(tmp_path / "gtsrb")
    bad = runner.invoke(
        cli, ["train", "features", "--gtsrb", str(root), "--exclude-classes", "1,x", "-o", "m"]
    )
    assert bad.exit_code == 2 and "comma-separated" in bad.output
    not_model = tmp_path / "junk.safetensors"
    not_model.write_text("junk")
    result = runner.invoke(cli, ["evaluate", "features", "--gtsrb", str(root), "--model", str(not_model)])
    assert result.exit_code == 1 and result.output.startswith("Error: ") and "Traceback" not in result.output
