"""Fine-tuning CNN^F with a detector head: learns the windows, keeps the GTSRB head, records what it did."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from recipe_fixtures import BLUE, RED, training_files

from geosigns.catalogue import load_catalogue
from geosigns.detect.features import load_feature_net, preprocess
from geosigns.detect.model import ScaleConfig
from geosigns.errors import ModelFileError
from geosigns.train.examples import ExampleSet
from geosigns.train.finetune import (
    FinetuneConfig,
    FinetuneFiles,
    FinetuneRecipe,
    finetune,
    finetune_data_from_files,
    train_finetuned,
)
from geosigns.train.gtsrb import GtsrbCrops
from tests.detector_fixtures import coloured_patches, random_feature_net

CLASSES = ("DE:237", "DE:267", "background")


def toy_windows(n: int, seed: int) -> ExampleSet:
    rng = np.random.default_rng(seed)
    parts = [coloured_patches(n, (30, 60, 220), rng), coloured_patches(n, (220, 30, 30), rng)]
    plain = rng.integers(60, 120, (n, 32, 32, 3)).astype(np.uint8)
    patches = np.concatenate([*parts, plain])
    pad = np.pad(patches, ((0, 0), (4, 4), (4, 4), (0, 0)), mode="edge")  # 40 px canvases
    labels = np.array([c for c in CLASSES for _ in range(n)], object)
    return ExampleSet(pad, labels, np.array([f"toy-{i}" for i in range(len(labels))], object))


def head_accuracy(result, windows: ExampleSet) -> float:
    with torch.no_grad():
        feats = result.feature_net.features(preprocess(windows.patches[:, 4:36, 4:36])).flatten(1).numpy()
    logits = feats @ result.head.weight.T + result.head.bias
    predicted = np.array(CLASSES)[logits.argmax(1)]
    return float((predicted == windows.labels.astype(str)).mean())


def test_finetune_learns_the_windows_and_keeps_gtsrb_outputs() -> None:
    net, info = random_feature_net()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    rng = np.random.default_rng(5)
    gtsrb = GtsrbCrops(
        images=rng.integers(0, 255, (60, 44, 44, 3)).astype(np.uint8),
        class_ids=np.array([0, 1, 2] * 20),
        paths=(),
        skipped=(),
    )
    config = FinetuneConfig(epochs=4, batch_size=32, max_lr=0.05, n_threads=1)
    result = finetune(net, info.class_ids, toy_windows(40, 0), CLASSES, gtsrb, config)
    assert head_accuracy(result, toy_windows(30, 1)) > 0.9
    assert result.head.weight.shape == (3, 128) and result.head.bias.shape == (3,)
    assert result.feature_net.n_classes == 3  # CNN^F keeps its own (GTSRB) outputs
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())  # the input is untouched
    assert result.record["windows"] == {"DE:237": 40, "DE:267": 40, "background": 40}
    assert result.record["gtsrb_crops"] == 60 and len(result.record["history"]) == 4
    again = finetune(net, info.class_ids, toy_windows(40, 0), CLASSES, gtsrb, config)
    assert np.array_equal(again.head.weight, result.head.weight)  # seeded: the same run twice


def test_finetune_continues_from_an_earlier_run() -> None:
    net, info = random_feature_net()
    config = FinetuneConfig(epochs=3, batch_size=32, max_lr=0.05, n_threads=1)
    first = finetune(net, info.class_ids, toy_windows(40, 0), CLASSES, None, config)
    more = finetune(
        net,
        info.class_ids,
        toy_windows(40, 2),
        CLASSES,
        None,
        FinetuneConfig(epochs=1, batch_size=32, max_lr=0.005, n_threads=1),
        first,
    )
    assert more.record["continued"] and head_accuracy(more, toy_windows(30, 1)) > 0.9


def test_finetune_refuses_labels_outside_the_classes() -> None:
    net, info = random_feature_net()
    with pytest.raises(ValueError, match="not among the classes"):
        finetune(net, info.class_ids, toy_windows(4, 0), ("DE:237", "background"), None)
    with pytest.raises(ValueError, match="no training windows"):
        finetune(net, info.class_ids, ExampleSet.empty(), CLASSES, None)


def test_train_finetuned_continues_a_model_with_one_more_round_of_mining(tmp_path: Path) -> None:
    files = training_files(tmp_path, {"DE:237": RED, "DE:240": BLUE})
    catalogue = load_catalogue()
    net, info = load_feature_net(files["features"])
    data = finetune_data_from_files(
        FinetuneFiles(
            files["boxes.csv"], files["validation.csv"], background_dir=files["streets"], mine_frames=2
        ),
        catalogue,
        seed=0,
    )
    recipe = FinetuneRecipe(finetune=FinetuneConfig(epochs=1, batch_size=32, n_threads=1), mine_epochs=1)
    scales = ScaleConfig(first_scale=1.0, n_scales=2)
    built = train_finetuned(data, catalogue, net, info, scales, None, recipe, {"command": "first build"})
    more = train_finetuned(data, catalogue, net, info, scales, None, recipe, {"command": "more"}, built)
    record = more.provenance["finetune"]
    assert len(built.provenance["finetune"]["rounds"]) == 2
    assert len(record["rounds"]) == 3  # the first build's two rounds, then the continued one
    assert record["rounds"][:2] == built.provenance["finetune"]["rounds"]
    assert record["continued_from"]["command"] == "first build"
    assert record["continued_from"]["mined"] == built.provenance["finetune"]["mined"]
    assert record["mining_frames"] == 2 and record["mined"] <= record["mining_false_boxes"]
    assert more.head is not None and built.head is not None
    assert not np.array_equal(more.head.weight, built.head.weight)  # it trained further
    with pytest.raises(ModelFileError, match="same data"):  # a model of other classes cannot go on
        other = replace(built, classes=("DE:237", "background"))
        train_finetuned(data, catalogue, net, info, scales, None, recipe, None, other)
