"""Model files: a faithful round trip, no code execution, clear errors for anything else."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from detector_fixtures import coloured_patches, random_feature_net, tiny_catalogue
from safetensors.torch import save_file

from geosigns.detect.features import save_feature_net
from geosigns.detect.forest import ForestConfig
from geosigns.detect.model import MODEL_FILE, README_FILE, load_model, save_model
from geosigns.errors import DatasetError, ModelFileError
from geosigns.train.detector import TrainConfig, fit_detector, patch_features, train_detector
from geosigns.train.examples import ExampleSet


def _examples(rng: np.random.Generator) -> tuple[ExampleSet, ExampleSet]:
    signs = np.concatenate(
        [coloured_patches(15, (220, 30, 30), rng), coloured_patches(15, (30, 30, 220), rng)]
    )
    labels = np.array(["DE:237"] * 15 + ["DE:240"] * 15, object)
    negatives = rng.integers(0, 256, (60, 32, 32, 3), dtype=np.uint8)
    return (
        ExampleSet(signs, labels, np.array(["t"] * 30, object)),
        ExampleSet(negatives, np.array(["background"] * 60, object), np.array(["t"] * 60, object)),
    )


def trained_model(combine: str = "forest", colour: bool = False):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    net, info = random_feature_net()
    examples, negatives = _examples(rng)
    config = TrainConfig(
        forest=ForestConfig(n_trees=10), combine=combine, augment_copies=1, colour_cells=colour
    )
    return train_detector(examples, negatives, tiny_catalogue(), net, info, config, {"command": "test"})


@pytest.mark.parametrize(
    ("name", "colour"), [("model", False), ("model.safetensors", False), ("model", True)]
)
def test_round_trip_keeps_predictions_thresholds_and_provenance(
    tmp_path: Path, name: str, colour: bool
) -> None:
    model = trained_model("mean", colour)
    model = model.with_net(
        thresholds={"DE:237": 0.3, "DE:240": float("inf")},
        nms_iou=0.3,
        part_suppression=True,
        part_bonus=False,
    )
    target = save_model(model, tmp_path / name)
    assert target.name == (MODEL_FILE if name == "model" else name)
    assert (tmp_path / name / README_FILE).is_file() == (name == "model")
    loaded = load_model(tmp_path / name)
    assert loaded.classes == ("DE:237", "DE:240", "background")
    assert loaded.thresholds == {"DE:237": 0.3, "DE:240": float("inf")}
    # box rules tuned on validation ride along
    assert loaded.nms_iou == 0.3 and loaded.part_suppression and not loaded.part_bonus
    assert loaded.provenance["command"] == "test"
    assert loaded.catalogue["DE:240"].parts == ("DE:237",)
    assert loaded.colour_cells is colour and loaded.feature_dim == model.feature_dim
    features = torch.from_numpy(
        patch_features(model.feature_net, _examples(np.random.default_rng(1))[0].patches, colour)
    )
    columns = features.T.reshape(model.feature_dim, -1, 1)
    with torch.no_grad():
        assert torch.equal(model.net.classify_features(columns), loaded.net.classify_features(columns))


def test_records_in_a_model_file_stay_strict_json(tmp_path: Path) -> None:
    # a validation group without truth has mAP NaN: the model's README must still parse as JSON
    model = trained_model("mean", False)
    model = model.with_net(provenance={"command": "test", "metrics": {"map": float("nan")}})
    save_model(model, tmp_path / "m")
    text = (tmp_path / "m" / README_FILE).read_text(encoding="utf-8")

    def refuse(constant: str) -> None:
        raise ValueError(constant)

    assert json.loads(text, parse_constant=refuse)["provenance"]["metrics"] == {"map": None}
    assert load_model(tmp_path / "m").provenance["metrics"] == {"map": None}


def test_training_separates_easy_toy_signs() -> None:
    model = trained_model()
    examples, negatives = _examples(np.random.default_rng(7))
    x = torch.from_numpy(
        patch_features(model.feature_net, np.concatenate([examples.patches, negatives.patches]))
    )
    with torch.no_grad():
        probs = model.net.classify_features(x.T.reshape(128, -1, 1))[:, :, 0]
    predicted = np.array(model.classes)[probs.argmax(0).numpy()]
    truth = np.concatenate([examples.labels, negatives.labels])
    assert (predicted == truth).mean() > 0.9


def test_training_refuses_unknown_classes_and_missing_negatives() -> None:
    net, info = random_feature_net()
    examples, negatives = _examples(np.random.default_rng(0))
    bad = ExampleSet(examples.patches, np.array(["DE:999"] * 30, object), examples.sources)
    with pytest.raises(DatasetError, match="DE:999"):
        train_detector(bad, negatives, tiny_catalogue(), net, info, TrainConfig())
    with pytest.raises(DatasetError, match="background"):
        train_detector(examples, ExampleSet.empty(), tiny_catalogue(), net, info, TrainConfig())


def test_files_that_are_not_models_give_a_clear_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00not a model at all")
    with pytest.raises(ModelFileError, match="not a geosigns detector model"):
        load_model(junk)
    pickled = tmp_path / "pickled.safetensors"
    pickled.write_bytes(pickle.dumps({"weights": [1, 2, 3]}))
    with pytest.raises(ModelFileError, match="not a geosigns detector model"):
        load_model(pickled)
    other = tmp_path / "other.safetensors"
    save_file({"x": torch.zeros(2)}, str(other), metadata={"format": "something-else"})
    with pytest.raises(ModelFileError, match="not a geosigns detector model"):
        load_model(other)
    net, info = random_feature_net()
    features = tmp_path / "features.safetensors"
    save_feature_net(net, info, features)
    with pytest.raises(ModelFileError, match="feature"):
        load_model(features)
    with pytest.raises(ModelFileError, match="does not exist"):
        load_model(tmp_path / "missing")


def _edit_document(target: Path, old: str, new: str) -> None:
    """A saved model file with one field of its JSON document changed (``old`` must be there)."""
    from safetensors import safe_open

    with safe_open(str(target), framework="pt") as handle:
        meta = handle.metadata()
        tensors = {k: handle.get_tensor(k) for k in handle.keys()}  # noqa: SIM118
    assert old in meta["model"]
    meta["model"] = meta["model"].replace(old, new)
    save_file(tensors, str(target), metadata=meta)


def test_damaged_model_is_reported(tmp_path: Path) -> None:
    target = save_model(trained_model(), tmp_path / "m")
    from safetensors import safe_open

    with safe_open(str(target), framework="pt") as handle:
        meta = handle.metadata()
        tensors = {k: handle.get_tensor(k) for k in handle.keys()}  # noqa: SIM118
    del tensors["forest.left"]
    save_file(tensors, str(target), metadata=meta)
    with pytest.raises(ModelFileError, match="damaged"):
        load_model(tmp_path / "m")
    # weights of NaN had loaded and found nothing, exit 0; a forest's infinite split values are sound
    name = next(k for k, t in tensors.items() if t.is_floating_point() and not k.startswith("forest."))
    save_model(trained_model(), tmp_path / "m")
    with safe_open(str(target), framework="pt") as handle:
        tensors = {k: handle.get_tensor(k) for k in handle.keys()}  # noqa: SIM118
    save_file({**tensors, name: torch.full_like(tensors[name], float("nan"))}, str(target), metadata=meta)
    with pytest.raises(ModelFileError, match=rf"damaged geosigns detector model \(weights {name} hold NaN\)"):
        load_model(tmp_path / "m")


@pytest.mark.parametrize("width", ['"wide"', "-1", "true"])
def test_a_bad_wide_frame_limit_in_a_model_file_is_reported(tmp_path: Path, width: str) -> None:
    _edit_document(
        save_model(trained_model(), tmp_path / "m"), '"max_width_px": null', f'"max_width_px": {width}'
    )
    with pytest.raises(ModelFileError, match="max_width_px must be a positive number of pixels"):
        load_model(tmp_path / "m")


def test_box_rules_round_trip_and_old_files_keep_the_windows_as_they_are(tmp_path: Path) -> None:
    old = trained_model()
    assert (old.box_voting, old.box_aspect, old.box_scales, old.box_aspects) == (False, False, {}, {})
    model = old.with_net(box_voting=True, box_aspect=True, box_scales={"DE:237": 0.96})
    loaded = load_model(save_model(model, tmp_path / "m"))
    assert (loaded.box_voting, loaded.box_aspect, loaded.box_scales) == (True, True, {"DE:237": 0.96})
    assert loaded.box_aspects == {}  # the tiny catalogue's signs are square
    from geosigns.catalogue import load_catalogue

    plates = loaded.with_net(catalogue=load_catalogue()).box_aspects
    assert plates == {"DE:1000-32": pytest.approx(600 / 450), "DE:1022-10": pytest.approx(600 / 450)}


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        # a pyramid that grows, or of many upscaled levels: the out-of-memory killer, not an error
        ('"factor": 1.3', '"factor": 0.5', r"scales\.factor must be a number in \(1, 4\]"),
        ('"first_scale": 1.0', '"first_scale": "big"', r"scales\.first_scale must be a number"),
        ('"n_scales": 8', '"n_scales": 1000', r"scales\.n_scales must be a number in \(0, 32\]"),
        ('"combine": "forest"', '"combine": "head"', "damaged"),  # a combine its parts cannot give
        ('"thresholds": {', '"thresholds": [1, 2], "x": {', "damaged"),
        # an overlap beyond (0, 1] keeps every duplicate; a NaN t_c silently detects nothing of its class
        ('"class_nms_iou": 0.5', '"class_nms_iou": 5', r"overlap in \(0, 1\], not 5\)"),
        ('"class_nms_iou": 0.5', '"class_nms_iou": 0', r"class_nms_iou must be an overlap in \(0, 1\]"),
        ('"DE:240": 0.5}', '"DE:240": NaN}', r"thresholds\['DE:240'\] must be a score >= 0 .*, not nan"),
        ('"DE:240": 0.5}', '"DE:240": -1}', r"thresholds\['DE:240'\] must be a score >= 0"),
        ('"DE:240": 0.5}', '"DE:240": 0.5, "DE:999": 0.5}', "'DE:999', which is not one of the model's"),
    ],
)
def test_a_model_file_that_cannot_detect_is_reported_when_loaded(
    tmp_path: Path, old: str, new: str, message: str
) -> None:
    _edit_document(save_model(trained_model(), tmp_path / "m"), old, new)
    with pytest.raises(ModelFileError, match=message):
        load_model(tmp_path / "m")


@pytest.mark.parametrize(
    ("scales", "message"),
    [
        ('{"DE:237": "big"}', r"box_scales\['DE:237'\] must be a number between 0\.5 and 2"),
        ('{"DE:237": 0.1}', r"box_scales\['DE:237'\] must be a number between 0\.5 and 2"),
        ("0.96", "box_scales must map classes to factors"),
    ],
)
def test_bad_box_scales_in_a_model_file_are_reported(tmp_path: Path, scales: str, message: str) -> None:
    _edit_document(save_model(trained_model(), tmp_path / "m"), '"box_scales": {}', f'"box_scales": {scales}')
    with pytest.raises(ModelFileError, match=message):
        load_model(tmp_path / "m")


def test_model_whose_forest_reads_other_features_than_its_layers_give_is_refused(tmp_path: Path) -> None:
    _edit_document(
        save_model(trained_model(colour=True), tmp_path / "m"),
        '"colour_cells": true',
        '"colour_cells": false',
    )
    with pytest.raises(ModelFileError, match="reads 176 features, the feature layers give 128"):
        load_model(tmp_path / "m")


def test_fit_refuses_feature_vectors_of_the_wrong_length() -> None:
    net, info = random_feature_net()
    x = np.zeros((4, 128), np.float32)
    labels = np.array(["DE:237", "DE:237", "background", "background"])
    config = TrainConfig(forest=ForestConfig(n_trees=2), colour_cells=True)
    with pytest.raises(ValueError, match="length 176"):
        fit_detector(x, labels, tiny_catalogue(), net, info, config)


def test_a_loaded_model_does_not_change_when_its_file_is_overwritten_in_place(tmp_path: Path) -> None:
    model = trained_model("mean")
    target = save_model(model, tmp_path / "model.safetensors")
    loaded = load_model(target)
    size = target.stat().st_size
    with target.open("r+b") as handle:  # what `cp other.safetensors model.safetensors` does: same inode
        handle.seek(size // 2)
        handle.write(b"\xff" * (size // 2))
    rows = _examples(np.random.default_rng(2))[0].patches
    features = torch.from_numpy(patch_features(model.feature_net, rows, False))
    columns = features.T.reshape(model.feature_dim, -1, 1)
    with torch.no_grad():
        assert torch.equal(model.net.classify_features(columns), loaded.net.classify_features(columns))


def test_a_wide_image_starts_the_pyramid_lower_so_the_smallest_box_covers_the_same_view(
    tmp_path: Path,
) -> None:
    from dataclasses import replace

    from geosigns.config import DetectConfig
    from geosigns.detect.detector import model_scales
    from geosigns.detect.model import ScaleConfig

    model = trained_model().with_net(scales=ScaleConfig(first_scale=1.6, n_scales=3, max_width_px=1360))
    assert model_scales(model, DetectConfig(), 1280) == pytest.approx([1.6, 1.6 / 1.3, 1.6 / 1.3**2])
    wide = model_scales(model, DetectConfig(), 1920)
    assert wide[0] == pytest.approx(1.6 * 1360 / 1920) and len(wide) == 3
    # a pyramid set in the config is taken as it is; models without the limit use one for every size
    assert model_scales(model, DetectConfig(first_scale=1.0), 1920)[0] == pytest.approx(1.0)
    plain = model.with_net(scales=replace(model.scales, max_width_px=None))
    assert model_scales(plain, DetectConfig(), 1920)[0] == pytest.approx(1.6)
    loaded = load_model(save_model(model, tmp_path / "m"))
    assert loaded.scales.max_width_px == 1360


def test_a_device_that_fails_is_no_damaged_model(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A CUDA out-of-memory error while moving a sound model had read "a damaged model; retrain it"."""
    import geosigns.detect.device as device_module
    from geosigns.detect.model import DetectorModel
    from geosigns.errors import GeosignsError

    target = save_model(trained_model(), tmp_path / "m")
    monkeypatch.setattr(device_module, "resolve_device", lambda device: torch.device("cuda:0"))
    real = DetectorModel.with_net

    def with_net(self: DetectorModel, **changes: object) -> DetectorModel:
        if "device" in changes:
            raise RuntimeError("CUDA out of memory. Tried to allocate 2.00 GiB\nmore details")
        return real(self, **changes)  # type: ignore[arg-type]

    monkeypatch.setattr(DetectorModel, "with_net", with_net)
    with pytest.raises(GeosignsError, match=r"cannot put the detector on cuda:0 \(CUDA out of memory") as e:
        load_model(target, device="cuda")
    assert not isinstance(e.value, ModelFileError) and "--device cpu" in str(e.value)


def test_a_class_without_a_threshold_is_named_when_the_model_loads(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    _edit_document(
        save_model(trained_model(), tmp_path / "m"), '"DE:237": 0.5, "DE:240": 0.5}', '"DE:237": 0.5}'
    )
    with caplog.at_level("WARNING"):
        model = load_model(tmp_path / "m")
    assert "DE:240" not in model.thresholds
    assert "has no threshold t_c for DE:240: its final boxes leave them out" in caplog.text
