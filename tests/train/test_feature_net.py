"""Training the feature network on GTSRB (``geosigns train features`` / ``evaluate features``)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from gtsrb_fixtures import make_kaggle

import geosigns
from geosigns.cli import cli
from geosigns.detect.features import PATCH_PX, load_feature_net, save_feature_net
from geosigns.errors import DatasetError
from geosigns.train import feature_net
from geosigns.train.feature_net import (
    CANVAS_PX,
    TrainConfig,
    augment,
    cutout,
    evaluate_feature_net,
    summarise,
    train_feature_net,
)

torch.set_num_threads(1)


def _tiny_config(**changes: object) -> TrainConfig:
    return dataclasses.replace(TrainConfig(epochs=1, batch_size=8, n_threads=1), **changes)  # type: ignore[arg-type]


def test_one_epoch_training_writes_a_loadable_model(tmp_path: Path) -> None:
    root = make_kaggle(tmp_path / "gtsrb", classes=(0, 3, 7), per_class=3)
    net, info = train_feature_net(root, _tiny_config(exclude_classes=(3,)), command="geosigns train features")
    assert info.class_ids == (0, 7)
    meta = info.metadata
    assert meta["command"] == "geosigns train features" and meta["epochs"] == 1 and meta["seed"] == 0
    assert meta["data"]["train_images"] == 6 and meta["test"]["n"] == 2
    assert meta["git_revision"]
    # one epoch on 6 images stays at chance (test_training_is_reproducible_and_learns_tiny_classes learns);
    # what is checked here: the recorded test accuracy is the model's own on the test split
    evaluation = evaluate_feature_net(net, info, root, n_threads=1)
    assert evaluation.n == 2 and meta["test"]["accuracy"] == pytest.approx(evaluation.accuracy)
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
    trained = result.output
    assert "2 classes, test accuracy" in trained and out.is_file()
    again = runner.invoke(cli, args)
    assert again.exit_code == 1 and "exists; pass --force" in again.output
    result = runner.invoke(
        cli, ["evaluate", "features", "--gtsrb", str(root), "--model", str(out), "--format", "json"]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["n"] == 2 and set(report["per_class"]) == {"0", "3"}
    # one epoch stays at chance; the evaluation agrees with training's test accuracy and its own classes
    assert f"test accuracy {report['accuracy']:.4f} (n=2)" in trained
    per_class = report["per_class"].values()
    assert report["accuracy"] == pytest.approx(sum(c["n"] * c["accuracy"] for c in per_class) / report["n"])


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


def test_the_test_index_is_checked_before_training(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """It had trained every epoch, then failed on the evaluation and thrown the network away."""
    root = make_kaggle(tmp_path / "gtsrb")
    (root / "Test.csv").unlink()
    monkeypatch.setattr(feature_net, "FeatureNet", None)  # constructing the network would fail the test
    with pytest.raises(DatasetError, match=r"holds Train\.csv but no Test\.csv"):
        train_feature_net(root, _tiny_config())


def test_one_class_is_no_classifier(tmp_path: Path) -> None:
    """A softmax over one class has no gradient: it had 'trained' to loss 0 and test accuracy 1.0."""
    root = make_kaggle(tmp_path / "gtsrb", classes=(0, 3))
    with pytest.raises(DatasetError, match=r"1 class\(es\) after --exclude-classes; a classifier needs"):
        train_feature_net(root, _tiny_config(exclude_classes=(3,)))


def test_the_revision_watches_the_training_code_that_exists() -> None:
    """The watched files had been renamed: a changed training file never showed as -dirty."""
    package = Path(geosigns.__file__).parent
    assert all((package / path).is_file() for path in feature_net._TRAINING_CODE)
    assert "train/feature_net.py" in feature_net._TRAINING_CODE
