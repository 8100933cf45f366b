"""`geosigns train finetune`: windows of boxed frames, mining, t_c on validation, all in the model file."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner
from gtsrb_fixtures import make_kaggle
from recipe_fixtures import BLUE, RED, training_files

from geosigns.cli import cli
from geosigns.detect.model import default_model_path, load_model
from geosigns.train.finetune import FinetuneRecipe
from geosigns.train.thresholds import FALSE_BOX_BUDGET, NMS_CHOICES, PART_BONUS_CHOICES, SHRINK_BOXES

SHIPPED = default_model_path()


def _args(files: dict[str, Path], out: Path) -> list[str]:
    return [
        "train",
        "finetune",
        "--boxes",
        str(files["boxes.csv"]),
        "--validation",
        str(files["validation.csv"]),
        "--backgrounds",
        str(files["streets"]),
        "--features",
        str(files["features"]),
        "--epochs",
        "1",
        "--mine-frames",
        "2",
        "--mine-epochs",
        "1",
        "-o",
        str(out),
    ]


def test_cli_train_finetune_writes_a_head_model_with_its_recipe(tmp_path: Path) -> None:
    files = training_files(tmp_path, {"DE:237": RED, "DE:240": BLUE})
    out = tmp_path / "model"
    result = CliRunner().invoke(cli, _args(files, out))
    assert result.exit_code == 0, result.output
    assert "validation mAP" in result.output and "t_c DE:237" in result.output
    model = load_model(out)
    assert model.combine == "head" and model.forest is None and model.head is not None
    assert model.classes == ("DE:237", "DE:240", "background")
    assert set(model.thresholds) >= {"DE:237", "DE:240"}
    record = model.provenance["finetune"]
    assert record["mining_frames"] == 2 and len(record["rounds"]) == 2
    assert 0 < record["mined"] <= record["mining_false_boxes"]
    assert record["data"]["windows"]["DE:237"] == 2 * 3  # two training scenes, three windows each
    assert record["validation_images"] == 2
    rules = record["box_rules"]  # the global NMS overlap with the best validation mAP, stored in the model
    # every overlap, suppression on/off; the parts bonus off by default (--part-bonus)
    assert len(rules["map_per_rule"]) == 2 * len(NMS_CHOICES) and rules["part_bonus_choices"] == [False]
    assert model.nms_iou == rules["nms_iou"] in NMS_CHOICES
    assert model.part_suppression is rules["part_suppression"]
    assert model.part_bonus is rules["part_bonus"] is False
    assert record["recipe"]["part_bonus"] == FinetuneRecipe.part_bonus == "off"  # the CLI's default
    # the CLI's default budget is the library's (it does not import training to read it)
    assert record["recipe"]["false_box_budget"] == rules["false_box_budget"] == FALSE_BOX_BUDGET
    assert record["recipe"]["shrink_boxes"] == rules["shrink_boxes"] == SHRINK_BOXES
    assert record["recipe"]["t_c_beta"] == rules["t_c_beta"] == FinetuneRecipe.t_c_beta == 2.0
    assert model.provenance["command"].startswith("geosigns ")
    assert model.gate is not None  # kept from the base model (the shipped one)
    assert model.feature_info.metadata["fine_tuned"]["thresholds"].keys() == record["thresholds"].keys()
    again = CliRunner().invoke(cli, _args(files, out))
    assert again.exit_code == 1 and "--force" in again.output  # never overwrites silently
    # one more round of mining for the model just built; its two rounds stay in the record
    more = CliRunner().invoke(cli, [*_args(files, tmp_path / "more"), "--continue-from", str(out)])
    assert more.exit_code == 0, more.output
    continued = load_model(tmp_path / "more").provenance["finetune"]
    assert len(continued["rounds"]) == 3 and continued["rounds"][:2] == record["rounds"]
    assert continued["continued_from"]["command"] == model.provenance["command"]
    # a model of other classes (the shipped one) cannot go on with these files: one line, nothing written
    shipped = CliRunner().invoke(cli, [*_args(files, tmp_path / "m"), "--continue-from", str(SHIPPED)])
    assert shipped.exit_code == 1 and len(shipped.output.strip().splitlines()) == 1
    assert "same data" in shipped.output and not (tmp_path / "m").exists()


def test_cli_train_finetune_bad_inputs_give_one_line(tmp_path: Path) -> None:
    files = training_files(tmp_path, {"DE:237": RED})
    other = tmp_path / "other.csv"
    other.write_text("image,x1,y1,x2,y2,class\nscene2.png,10,10,30,30,DE:205\n")
    args = _args(files, tmp_path / "m1")
    args[args.index("--validation") + 1] = str(other)
    result = CliRunner().invoke(cli, args)
    warning, error = result.output.splitlines()  # the class it left out, then why that is fatal
    assert "not in the catalogue are not scored: 'DE:205' (1)" in warning
    assert result.exit_code == 1 and error == (
        "Error: fine-tuning tunes t_c on validation frames: give a validation box CSV with boxes of the "
        "catalogue's classes (images never trained on)"
    )
    args = _args(files, tmp_path / "m2")
    args[args.index("--boxes") + 1] = str(other)
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 1 and "no box of the catalogue" in result.output
    not_gtsrb = tmp_path / "not-gtsrb"
    not_gtsrb.mkdir()
    result = CliRunner().invoke(cli, [*_args(files, tmp_path / "m3"), "--gtsrb", str(not_gtsrb)])
    assert result.exit_code == 1 and "GTSRB root folder" in result.output
    result = CliRunner().invoke(cli, [*_args(files, tmp_path / "m4"), "--false-box-budget", "-1"])
    assert result.exit_code == 2 and "--false-box-budget" in result.output
    assert not (tmp_path / "m4").exists()
    result = CliRunner().invoke(cli, [*_args(files, tmp_path / "m5"), "--t-c-shrink", "-0.5"])
    assert result.exit_code == 2 and "--t-c-shrink" in result.output
    assert not (tmp_path / "m5").exists()
    result = CliRunner().invoke(cli, [*_args(files, tmp_path / "m7"), "--t-c-beta", "0"])
    assert result.exit_code == 2 and "--t-c-beta" in result.output
    assert not (tmp_path / "m7").exists()
    with pytest.raises(ValueError, match="t_c_beta must be > 0"):
        FinetuneRecipe(t_c_beta=0.0)
    result = CliRunner().invoke(cli, [*_args(files, tmp_path / "m6"), "--part-bonus", "maybe"])
    assert result.exit_code == 2 and "--part-bonus" in result.output
    with pytest.raises(ValueError, match="part_bonus must be one of off, on, auto"):
        FinetuneRecipe(part_bonus="maybe")
    # the CLI spells the choices out (it does not import training): they are the library's
    command = cli.commands["train"].commands["finetune"]
    option = next(p for p in command.params if p.name == "part_bonus")
    assert set(option.type.choices) == set(PART_BONUS_CHOICES)
    assert not (tmp_path / "m3").exists()  # nothing half-written
    result = CliRunner().invoke(cli, ["train", "finetune", "--boxes", str(files["boxes.csv"]), "-o", "x"])
    assert result.exit_code == 2 and "--validation" in result.output


def test_gtsrb_crops_of_classes_the_feature_network_lacks_are_left_out(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """CNN^F's own head has no output for them: a KeyError had ended the run after the data was cut."""
    files = training_files(tmp_path, {"DE:237": RED})
    gtsrb = make_kaggle(tmp_path / "gtsrb", classes=(0, 3), per_class=3)  # the network knows 0, 1, 2
    result = CliRunner().invoke(cli, [*_args(files, tmp_path / "m"), "--gtsrb", str(gtsrb)])
    assert result.exit_code == 0, result.output
    assert "--gtsrb: 3 crops of classes the feature network lacks left out" in result.output
    none = make_kaggle(tmp_path / "other", classes=(3, 4), per_class=2)
    result = CliRunner().invoke(cli, [*_args(files, tmp_path / "n"), "--gtsrb", str(none)])
    assert result.exit_code == 1 and "--gtsrb holds none of the 3 GTSRB classes" in result.output
    assert not (tmp_path / "n").exists()
