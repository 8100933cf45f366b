"""`geosigns train forest` and `geosigns detect` end to end on tiny generated data."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner
from detector_fixtures import coloured_patches, random_feature_net

from geosigns.cli import cli
from geosigns.detect.boxes import iou_matrix
from geosigns.detect.features import save_feature_net
from geosigns.detect.model import load_model
from geosigns.records import DETECTION_COLUMNS


def _setup(tmp_path: Path) -> tuple[Path, Path, Path]:
    rng = np.random.default_rng(0)
    for i, patch in enumerate(coloured_patches(15, (220, 30, 30), rng)):
        target = tmp_path / "crops" / "DE_237" / f"{i}.png"
        target.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(target), patch[..., ::-1])
    (tmp_path / "streets").mkdir()
    street = rng.integers(60, 120, (120, 160, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "streets" / "a.jpg"), street)
    scene = street.copy()
    scene[40:72, 60:92] = coloured_patches(1, (220, 30, 30), rng)[0]
    cv2.imwrite(str(tmp_path / "scene.png"), scene[..., ::-1])
    net, info = random_feature_net()
    save_feature_net(net, info, tmp_path / "features.safetensors")
    return tmp_path / "crops", tmp_path / "streets", tmp_path / "features.safetensors"


@pytest.mark.parametrize("colour", [False, True])
def test_train_then_detect_prints_csv_and_json(tmp_path: Path, colour: bool) -> None:
    crops, streets, features = _setup(tmp_path)
    runner = CliRunner()
    args = [
        "train",
        "forest",
        "--examples",
        str(crops),
        "--backgrounds",
        str(streets),
        "--n-background",
        "60",
        "--features",
        str(features),
        "--trees",
        "10",
        "--n-scales",
        "2",
        "--colour-cells" if colour else "--no-colour-cells",
        "-o",
        str(tmp_path / "model"),
    ]
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert load_model(tmp_path / "model").colour_cells is colour
    assert "DE:237 15" in result.output and "background 60" in result.output
    again = runner.invoke(cli, args)
    assert again.exit_code == 1 and "--force" in again.output

    scene = str(tmp_path / "scene.png")
    result = runner.invoke(cli, ["detect", scene, "--model", str(tmp_path / "model")])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0] == ",".join(DETECTION_COLUMNS)
    rows = [line.split(",") for line in lines[1:]]
    assert rows and all(r[0] == scene and r[1] == "DE:237" for r in rows)
    # the sign fills scene[40:72, 60:92]: a box on it, whatever else the tiny forest fires on
    boxes = np.array([[float(v) for v in r[3:7]] for r in rows])
    assert iou_matrix(boxes, np.array([[60.0, 40.0, 92.0, 72.0]])).max() > 0.5

    result = runner.invoke(cli, ["detect", scene, "--model", str(tmp_path / "model"), "--format", "json"])
    records = json.loads(result.output)
    assert len(records) == len(rows) and all(set(r) == set(DETECTION_COLUMNS) for r in records)


def test_detect_reports_a_file_that_is_not_a_model(tmp_path: Path) -> None:
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"nope")
    runner = CliRunner()
    result = runner.invoke(cli, ["detect", str(junk), "--model", str(junk)])
    assert result.exit_code == 1
    assert result.output.startswith("Error: ") and len(result.output.strip().splitlines()) == 1
    assert "is not a geosigns detector model" in result.output  # the model is read before any image


def test_detect_all_candidates_adds_the_boxes_below_each_threshold(tmp_path: Path) -> None:
    crops, streets, features = _setup(tmp_path)
    runner = CliRunner()
    train = ["train", "forest", "--examples", str(crops), "--backgrounds", str(streets)]
    train += ["--n-background", "60", "--features", str(features), "--trees", "10", "--n-scales", "2"]
    assert runner.invoke(cli, [*train, "-o", str(tmp_path / "model")]).exit_code == 0
    scene, model = str(tmp_path / "scene.png"), str(tmp_path / "model")
    final = runner.invoke(cli, ["detect", scene, "--model", model, "--device", "cpu"])
    every = runner.invoke(cli, ["detect", scene, "--model", model, "--all-candidates", "--t-min", "0.05"])
    assert final.exit_code == 0 and every.exit_code == 0, every.output
    final_rows = {tuple(line.split(",")[1:]) for line in final.output.splitlines()[1:]}
    every_rows = [line.split(",") for line in every.output.splitlines()[1:]]
    assert final_rows <= {tuple(r[1:]) for r in every_rows}
    t_c = load_model(tmp_path / "model").thresholds["DE:237"]
    assert any(float(r[2]) < t_c for r in every_rows)  # candidates a t_c would have dropped
    assert all(float(r[2]) >= 0.05 for r in every_rows)
    exact = runner.invoke(cli, ["detect", scene, "--model", model, "--exact"])
    assert exact.output == final.output  # a model without a gate: the same boxes
    bad = runner.invoke(cli, ["detect", scene, "--model", model, "--device", "tpu"])
    assert bad.exit_code == 2
    # a file name of another system's encoding had been an internal error (the CSV takes no such bytes)
    latin = tmp_path / os.fsdecode(b"sc\xe8ne.png")
    shutil.copy(scene, latin)
    named = runner.invoke(
        cli, ["detect", str(latin), "--model", model, "--all-candidates", "--t-min", "0.05"]
    )
    assert named.exit_code == 0 and named.output.splitlines()[1:]
    assert all(line.startswith(f"{tmp_path}/sc\\xe8ne.png,") for line in named.output.splitlines()[1:])


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message on a machine without a GPU")
def test_detect_on_cuda_without_a_gpu_says_what_to_do(tmp_path: Path) -> None:
    (tmp_path / "x.jpg").write_bytes(b"the device is checked before any image is read")
    result = CliRunner().invoke(cli, ["detect", str(tmp_path / "x.jpg"), "--device", "cuda"])
    assert result.exit_code == 1
    assert "no CUDA GPU" in result.output and "--device cpu" in result.output


def test_detect_on_missing_or_unreadable_images(tmp_path: Path) -> None:
    """A missing path is a usage error; an unreadable file is skipped with one warning, and when no
    input could be read the command fails (it had printed a header and exited 0)."""
    runner = CliRunner()
    result = runner.invoke(cli, ["detect", str(tmp_path / "nope.jpg")])
    assert result.exit_code == 2 and "does not exist" in result.stderr
    text = tmp_path / "notes.jpg"
    text.write_text("not an image")
    result = runner.invoke(cli, ["detect", str(text)])
    assert result.exit_code == 1 and result.stdout == ""
    assert f"Error: none of the 1 image(s) could be read (first: {text})" in result.stderr
    image = tmp_path / "plain.png"
    cv2.imwrite(str(image), np.full((48, 64, 3), 120, np.uint8))
    result = runner.invoke(cli, ["detect", str(text), str(image)])
    assert result.exit_code == 0 and result.stdout.splitlines()[0] == ",".join(DETECTION_COLUMNS)
    assert result.stderr.count(str(text)) == 1  # the skipped file, named once
