"""The training recipe: mining adds false-positive windows as background, combine 'auto' keeps the head
with the best validation mAP, t_c and the recipe land in the model, and `geosigns train forest` runs it."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from detector_fixtures import random_feature_net
from recipe_fixtures import BLUE, RED, discs, street, training_files, with_sign, write_rgb

from geosigns.catalogue import load_catalogue
from geosigns.cli import cli
from geosigns.config import DetectConfig
from geosigns.detect.boxes import Boxes, iou_matrix
from geosigns.detect.crops import sign_window
from geosigns.detect.forest import ForestConfig
from geosigns.detect.model import ScaleConfig, load_model
from geosigns.errors import DatasetError
from geosigns.evaluate.detection import truth_boxes
from geosigns.evaluate.labelled import LabelledImage, read_labelled_csv
from geosigns.train import recipe
from geosigns.train.detector import TrainConfig, train_detector
from geosigns.train.examples import ExampleSet
from geosigns.train.mining import mine_hard_negatives
from geosigns.train.recipe import RecipeConfig, RecipeData, train_recipe
from geosigns.train.thresholds import FALLBACK_POOLED, SHRINK_BOXES

SMALL = TrainConfig(
    forest=ForestConfig(n_trees=8, class_weight="balanced_subsample"),
    scales=ScaleConfig(first_scale=1.0, n_scales=1),
)


def _sets(rng: np.random.Generator) -> tuple[ExampleSet, ExampleSet]:
    signs = np.concatenate([discs(15, RED, rng), discs(15, BLUE, rng)])
    labels = np.array(["DE:237"] * 15 + ["DE:240"] * 15, object)
    examples = ExampleSet(signs, labels, np.array(["toy"] * 30, object))
    bg = rng.integers(60, 120, (80, 32, 32, 3)).astype(np.uint8)
    negatives = ExampleSet(bg, np.array(["background"] * 80, object), np.array(["noise"] * 80, object))
    return examples, negatives


def test_mining_adds_false_positive_windows_as_background() -> None:
    rng = np.random.default_rng(1)
    examples, negatives = _sets(rng)
    catalogue = load_catalogue()
    net, info = random_feature_net()
    model = train_detector(examples, negatives, catalogue, net, info, SMALL)
    # a red disc nobody labelled is a false positive; one listed in the truth is kept clear
    unlabelled, labelled = street(rng), street(rng)
    with_sign(unlabelled, RED, 60, 40, rng)
    box = with_sign(labelled, RED, 60, 40, rng)
    frames = [
        LabelledImage("unlabelled", truth_boxes([]), pixels=unlabelled),
        LabelledImage("labelled", truth_boxes([(box, "DE:237")]), pixels=labelled),
    ]
    mined, n_false = mine_hard_negatives(model, frames, limit=50, cfg=DetectConfig(t_min=0.3))
    assert 0 < len(mined) <= n_false and set(mined.labels) == {"background"}
    assert mined.patches.shape[1:] == (32, 32, 3)
    from_unlabelled = [s for s in mined.sources if s.startswith("mined:unlabelled:")]
    assert from_unlabelled, mined.sources
    for source in mined.sources:  # nothing mined on the labelled sign
        if source.startswith("mined:labelled:"):
            x, y, side = (float(v) for v in source.rsplit(":", 1)[1].split(","))
            assert iou_matrix(np.array([[x, y, x + side, y + side]]), np.array([box])).max() == 0
    few, n_false_again = mine_hard_negatives(model, frames, limit=2, cfg=DetectConfig(t_min=0.3))
    assert len(few) == 2 and n_false_again == n_false
    assert sign_window((10, 10, 34, 34)) == pytest.approx((6, 6, 38, 38))


def test_recipe_mines_retrains_and_records_it() -> None:
    rng = np.random.default_rng(2)
    examples, negatives = _sets(rng)
    frame = street(rng)
    with_sign(frame, RED, 60, 40, rng)
    data = RecipeData(examples, negatives, mining=[LabelledImage("f", truth_boxes([]), pixels=frame)])
    config = RecipeConfig(train=SMALL, combine="forest", detect=DetectConfig(t_min=0.3), mine_per_round=20)
    net, info = random_feature_net()
    model = train_recipe(data, load_catalogue(), net, info, config, {"command": "test"})
    rec = model.provenance["recipe"]
    assert 0 < rec["mining"][0]["added"] <= rec["mining"][0]["false_boxes"]
    assert model.provenance["train_counts"]["background"] == 80 + rec["mining"][0]["added"]
    assert rec["tuned_on"] == "held-out examples" and model.combine == "forest" and model.head is None
    assert set(model.thresholds) == {"DE:237", "DE:240"}
    assert model.provenance["command"] == "test" and "git_revision" in model.provenance


@pytest.mark.parametrize("better", ["forest", "geomean"])
def test_combine_auto_keeps_the_head_with_the_best_validation_map(
    monkeypatch: pytest.MonkeyPatch, better: str
) -> None:
    """Validation boxes are constructed: the ``better`` variant finds the sign, every other one fires
    beside it first. Auto must keep ``better`` and its thresholds."""
    rng = np.random.default_rng(3)
    examples, negatives = _sets(rng)
    truth = truth_boxes([((10, 10, 34, 34), "DE:237")])
    good = Boxes(np.array([[10, 10, 34, 34.0]]), np.array([0.8]), np.array(["DE:237"], object))
    bad = Boxes(np.array([[80, 80, 104, 104.0]]), np.array([0.9]), np.array(["DE:237"], object))

    def fake(model: object, images: list, cfg: object, variants: list[str]) -> dict[str, list[Boxes]]:
        return {v: [good if v == better else bad] for v in variants}

    monkeypatch.setattr(recipe, "detect_variants", fake)
    validation = [LabelledImage("v", truth, pixels=street(rng))]
    net, info = random_feature_net()
    model = train_recipe(
        RecipeData(examples, negatives, validation=validation),
        load_catalogue(),
        net,
        info,
        RecipeConfig(train=SMALL),
    )
    rec = model.provenance["recipe"]
    assert model.combine == better and rec["combine"] == better
    assert rec["combine_map"][better] == 1.0 and all(
        v == 0.0 for k, v in rec["combine_map"].items() if k != better
    )
    assert model.thresholds["DE:237"] == pytest.approx(0.8)
    assert rec["thresholds"]["DE:237"]["source"].startswith("validation")
    # no DE:240 truth: the pooled cut, here DE:237's only box
    assert rec["thresholds"]["DE:240"]["source"] == "fallback: the pooled cut (no truth)"
    assert model.thresholds["DE:240"] == pytest.approx(0.8)
    assert (model.forest is not None) == (better != "head") and (model.head is not None) == (
        better != "forest"
    )


def test_recipe_input_errors() -> None:
    rng = np.random.default_rng(4)
    examples, negatives = _sets(rng)
    net, info = random_feature_net()
    catalogue = load_catalogue()
    empty_truth = [LabelledImage("v", truth_boxes([]), pixels=street(rng))]
    with pytest.raises(DatasetError, match="hold no box"):
        train_recipe(RecipeData(examples, negatives, validation=empty_truth), catalogue, net, info)
    with pytest.raises(DatasetError, match="gate needs frames"):
        train_recipe(
            RecipeData(examples, negatives), catalogue, net, info, RecipeConfig(gate=recipe.GateTrainConfig())
        )
    with pytest.raises(ValueError, match="combine"):
        RecipeConfig(combine="best")
    with pytest.raises(ValueError, match="t_c_beta"):
        RecipeConfig(t_c_beta=0.0)


def test_validation_csv_reader(tmp_path: Path) -> None:
    (tmp_path / "a.png").write_bytes(b"")
    (tmp_path / "v.csv").write_text(
        "image,x1,y1,x2,y2,class\na.png,1,2,30,40,DE_237\na.png,5,5,9,9,DE:205\nb.png,,,,,\n"
    )
    with pytest.raises(DatasetError, match=r"b\.png does not exist"):
        read_labelled_csv(tmp_path / "v.csv", ["DE:237"])
    (tmp_path / "b.png").write_bytes(b"")
    images = read_labelled_csv(tmp_path / "v.csv", ["DE:237"])
    assert [im.name for im in images] == ["a.png", "b.png"]
    assert images[0].truth.labels.tolist() == ["DE:237"] and len(images[1].truth) == 0
    (tmp_path / "e.csv").write_text("image,x1,y1,x2,y2,class\n")
    with pytest.raises(DatasetError, match="lists no images"):
        read_labelled_csv(tmp_path / "e.csv")
    (tmp_path / "x.csv").write_text("image,x1,y1,x2,y2,class\na.png,1,2,x,4,DE:237\n")
    with pytest.raises(DatasetError, match="line 2"):
        read_labelled_csv(tmp_path / "x.csv")


def _train_args(files: dict[str, Path], out: Path) -> list[str]:
    return [
        "train",
        "forest",
        "--examples",
        str(files["crops"]),
        "--backgrounds",
        str(files["streets"]),
        "--n-background",
        "60",
        "--features",
        str(files["features"]),
        "--trees",
        "8",
        "--n-scales",
        "1",
        "-o",
        str(out),
    ]


def test_cli_train_forest_with_validation_records_t_c_and_the_recipe(tmp_path: Path) -> None:
    files = training_files(tmp_path, {"DE:237": RED, "DE:240": BLUE})
    out = tmp_path / "model"
    args = [*_train_args(files, out), "--validation", str(files["validation.csv"]), "--mine-frames", "2"]
    args += ["--boxes", str(files["boxes.csv"]), "--gate", "--gate-epochs", "1"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert "head " in result.output and "t_c DE:237" in result.output
    model = load_model(out)
    rec = model.provenance["recipe"]
    assert rec["tuned_on"] == "validation" and rec["split"] == {"images": 2, "boxes": 4}
    assert rec["combine"] == model.combine and set(rec["combine_map"]) == {
        "forest",
        "head",
        "mean",
        "geomean",
    }
    assert set(rec["thresholds"]) == set(model.thresholds) == {"DE:237", "DE:240"}
    for code, t in rec["thresholds"].items():
        assert t["t_c"] == pytest.approx(model.thresholds[code], abs=1e-4) and t["source"]
    assert rec["mining"] and rec["mining"][0]["frames"] == 2
    assert model.gate is not None and rec["gate"]["frames"] == 2
    assert model.provenance["command"].startswith("geosigns ") and model.provenance["git_revision"]
    assert rec["data"]["validation_csv"] == str(files["validation.csv"])
    assert rec["config"]["shrink_boxes"] == SHRINK_BOXES  # the CLI's default is the library's
    assert rec["config"]["t_c_beta"] == 1.0  # best F1 unless --t-c-beta
    readable = json.loads((out / "detector.json").read_text())
    assert readable["provenance"]["recipe"]["thresholds"].keys() == rec["thresholds"].keys()


def test_cli_train_forest_bad_validation_inputs(tmp_path: Path) -> None:
    files = training_files(tmp_path, {"DE:237": RED})
    runner = CliRunner()
    empty = tmp_path / "empty.csv"
    empty.write_text("image,x1,y1,x2,y2,class\n")
    result = runner.invoke(cli, [*_train_args(files, tmp_path / "m1"), "--validation", str(empty)])
    assert result.exit_code == 1 and len(result.output.strip().splitlines()) == 1
    assert "lists no images" in result.output
    other = tmp_path / "other.csv"
    other.write_text("image,x1,y1,x2,y2,class\nscene2.png,10,10,30,30,DE:205\n")
    result = runner.invoke(cli, [*_train_args(files, tmp_path / "m2"), "--validation", str(other)])
    assert result.exit_code == 1 and "hold no box" in result.output
    result = runner.invoke(cli, [*_train_args(files, tmp_path / "m3"), "--gate"])
    assert result.exit_code == 1 and "gate needs frames" in result.output
    result = runner.invoke(cli, [*_train_args(files, tmp_path / "m5"), "--t-c-shrink", "-1"])
    assert result.exit_code == 2 and "--t-c-shrink" in result.output and not (tmp_path / "m5").exists()
    result = runner.invoke(cli, [*_train_args(files, tmp_path / "m6"), "--t-c-beta", "0"])
    assert result.exit_code == 2 and "--t-c-beta" in result.output and not (tmp_path / "m6").exists()
    # a class without validation truth: the documented fallback, with the CLI's default shrink the pooled cut
    two = training_files(tmp_path / "two", {"DE:237": RED, "DE:240": BLUE})
    only_237 = two["validation.csv"].with_name("only237.csv")
    lines = two["validation.csv"].read_text().splitlines()
    only_237.write_text("\n".join([lines[0], *[ln for ln in lines[1:] if ln.endswith("DE:237")]]) + "\n")
    result = runner.invoke(cli, [*_train_args(two, tmp_path / "m4"), "--validation", str(only_237)])
    assert result.exit_code == 0, result.output
    model = load_model(tmp_path / "m4")
    rec = model.provenance["recipe"]["thresholds"]
    assert rec["DE:240"]["source"] == f"{FALLBACK_POOLED} (no truth)"
    assert rec["DE:237"]["source"] == f"validation (shrunk to the pooled cut, {SHRINK_BOXES:g} boxes)"
    assert rec["DE:240"]["f1"] is None and rec["DE:240"]["ap"] is None  # a fallback has no F1 nor AP
    assert rec["DE:240"]["t_c"] == pytest.approx(model.thresholds["DE:240"], abs=1e-4)


def test_cli_train_forest_without_examples_is_a_usage_error(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["train", "forest", "-o", str(tmp_path / "m")])
    assert result.exit_code == 2 and "give labelled examples: a crop folder (--examples)" in result.stderr
    assert not (tmp_path / "m").exists()


def test_mining_keeps_frames_of_one_name_apart() -> None:
    """Two tours' frames share names (frame_00001.jpg): the false boxes found on one had been cut from the
    other, the last of that name (here a black frame), and trained as background."""
    rng = np.random.default_rng(1)
    examples, negatives = _sets(rng)
    model = train_detector(examples, negatives, load_catalogue(), *random_feature_net(), SMALL)
    busy = street(rng)
    with_sign(busy, RED, 60, 40, rng)  # unlabelled: a false positive
    black = np.zeros_like(busy)
    cfg = DetectConfig(t_min=0.3)
    apart = [LabelledImage("a/frame_00001.jpg", truth_boxes([]), pixels=p) for p in (busy, black)]
    alike = [LabelledImage("frame_00001.jpg", truth_boxes([]), pixels=p) for p in (busy, black)]
    expected, n_false = mine_hard_negatives(model, apart, limit=50, cfg=cfg)
    mined, n_false_alike = mine_hard_negatives(model, alike, limit=50, cfg=cfg)
    assert len(expected) and n_false_alike == n_false
    assert np.array_equal(mined.patches, expected.patches) and mined.patches.any()
    # a limit of 0 keeps none, but still says how many false boxes there were
    none, n_false_none = mine_hard_negatives(model, alike, limit=0, cfg=cfg)
    assert len(none) == 0 and n_false_none == n_false


def test_examples_of_no_catalogue_class_are_refused() -> None:
    """Only 'other' examples had written a detector of no sign class, exit 0."""
    rng = np.random.default_rng(2)
    examples, negatives = _sets(rng)
    others = ExampleSet(examples.patches, np.array(["other"] * len(examples), object), examples.sources)
    with pytest.raises(DatasetError, match="no examples of a catalogue sign class"):
        train_detector(others, negatives, load_catalogue(), *random_feature_net(), SMALL)


def test_a_held_out_example_takes_its_augmented_views_along(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without validation, t_c is tuned on held-out examples: their jittered views had stayed in the rows
    the tuning model was fitted on (20 of 24 held-out examples), so it scored near-duplicates of its own
    training data."""
    rng = np.random.default_rng(5)
    examples, negatives = _sets(rng)
    negatives = ExampleSet(  # sources as files give them: one per patch
        negatives.patches, negatives.labels, np.array([f"bg:{i}" for i in range(len(negatives))], object)
    )
    seen: dict[str, np.ndarray] = {}
    fitted: list[int] = []
    split, fit = recipe.holdout_split, recipe.fit_detector

    def recording_split(labels: np.ndarray, fraction: float, seed: int, groups: np.ndarray) -> np.ndarray:
        seen["out"], seen["groups"] = split(labels, fraction, seed, groups), np.asarray(groups)
        return seen["out"]

    def recording_fit(features: np.ndarray, *args: object, **kwargs: object) -> object:
        fitted.append(len(features))
        return fit(features, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(recipe, "holdout_split", recording_split)
    monkeypatch.setattr(recipe, "fit_detector", recording_fit)
    config = RecipeConfig(train=dataclasses.replace(SMALL, augment_copies=3), combine="forest")
    train_recipe(RecipeData(examples, negatives), load_catalogue(), *random_feature_net(), config)
    out, groups = seen["out"], seen["groups"]
    assert len(groups) == 30 + 80 + 30 * 3  # examples, negatives, three views of each sign example
    for g in np.unique(groups):  # an example and its views go out together, or stay together
        assert out[groups == g].all() or not out[groups == g].any()
    assert out[:30].sum() == 2 * 3 and out[30:110].sum() == 16  # 20 % of each class's examples
    assert fitted == [len(groups), len(groups) - int(out.sum())]


def test_validation_reads_class_spellings_as_training_does_and_names_what_it_drops(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A misspelt validation class had been dropped without a word (its signs then counted as false
    boxes), and only DE_ prefixes were read as DE: (training reads any country's)."""
    write_rgb(tmp_path / "a.png", street(np.random.default_rng(0)))
    (tmp_path / "v.csv").write_text(
        "image,x1,y1,x2,y2,class\na.png,1,2,30,40,DE_237\na.png,5,5,9,9,DE 240\na.png,5,5,9,9,other\n"
        "a.png,50,50,60,60,AT_1\n"
    )
    images = read_labelled_csv(tmp_path / "v.csv", ["DE:237", "DE:240", "AT:1"])
    assert images[0].truth.labels.tolist() == ["DE:237", "AT:1"]
    assert "not in the catalogue are not scored: 'DE 240' (1)" in caplog.text and "other" not in caplog.text
    # checked now, with the CSV's line, when asked (validation, before hours of training)
    (tmp_path / "out.csv").write_text(
        "image,x1,y1,x2,y2,class\na.png,1,2,30,40,DE:237\na.png,150,2,170,40,DE:237\n"
    )
    assert read_labelled_csv(tmp_path / "out.csv", ["DE:237"])  # images are read when used
    with pytest.raises(
        DatasetError, match=r"out\.csv line 3: box \[150\.0, 2\.0, 170\.0, 40\.0\] lies outside"
    ):
        read_labelled_csv(tmp_path / "out.csv", ["DE:237"], check_boxes=True)


def test_cli_train_forest_reads_image_only_rows_as_sign_free_frames_and_warns_of_fallback_t_c(
    tmp_path: Path,
) -> None:
    """A row with only `image` (a frame without signs, as validation and finetune read it) had been
    'class '' is not in the catalogue'; a class whose t_c fell back said so at INFO only."""
    files = training_files(tmp_path, {"DE:237": RED, "DE:240": BLUE})
    boxes = files["boxes.csv"]
    write_rgb(tmp_path / "empty.png", street(np.random.default_rng(9)))
    rows = [r for r in boxes.read_text().splitlines() if not r.endswith("DE:240")]
    boxes.write_text("\n".join([*rows, "empty.png,,,,,"]) + "\n")
    for extra in sorted((tmp_path / "crops" / "DE_240").iterdir())[1:]:
        extra.unlink()  # one DE:240 example: nothing to hold out, a fallback t_c
    out = tmp_path / "model"
    result = CliRunner().invoke(cli, [*_train_args(files, out), "--boxes", str(boxes), "--mine-frames", "5"])
    assert result.exit_code == 0, result.output
    assert "t_c not tuned for 1 class(es), a fallback instead" in result.output and "DE:240" in result.output
    model = load_model(out)
    rec = model.provenance["recipe"]
    every = {"scene0.png", "scene1.png", "empty.png", "s0.jpg", "s1.jpg"}  # the box CSV's and the streets
    assert len(rec["mining"]) and set(rec["data"]["mining_frames"]) == every
    # every record says which head ships (train.combine is otherwise an ignored default)
    assert rec["combine"] == model.combine == rec["config"]["train"]["combine"]
    assert model.provenance["train_config"]["combine"] == model.combine
