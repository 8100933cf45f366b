"""Training the box regression: examples carry the offsets back to their boxes, and the fit learns them."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from detector_fixtures import head_model

from geosigns.cli import cli
from geosigns.detect import detector
from geosigns.detect.boxes import Boxes
from geosigns.detect.model import load_model, save_model
from geosigns.detect.refine import apply_offsets, box_windows
from geosigns.errors import DatasetError
from geosigns.evaluate.detection import truth_boxes
from geosigns.evaluate.labelled import LabelledImage
from geosigns.provenance import git_revision
from geosigns.train.box_regression import fit_box_regressor, regression_examples, upright_boxes


def _frames(n: int, seed: int = 0) -> list[LabelledImage]:
    """Noisy grey frames with two discs each (a blue sign with a white rim) at known boxes."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        image = rng.integers(90, 140, (160, 240, 3), dtype=np.uint8)
        items = []
        for cx in (60.0, 170.0):
            r = float(rng.uniform(9, 26))
            cy = float(rng.uniform(40, 120))
            cv2.circle(
                image, (round(cx * 16), round(cy * 16)), round(r * 16), (240, 240, 240), -1, cv2.LINE_AA, 4
            )
            cv2.circle(
                image,
                (round(cx * 16), round(cy * 16)),
                round(0.85 * r * 16),
                (20, 60, 200),
                -1,
                cv2.LINE_AA,
                4,
            )
            items.append(((cx - r, cy - r, cx + r, cy + r), "DE:237"))
        out.append(LabelledImage(f"f{k}", truth_boxes(items), pixels=image))
    return out


def test_each_example_offset_leads_back_to_its_box() -> None:
    frames = _frames(2)
    x, y, frame_of = regression_examples(head_model(), frames, 3, np.random.default_rng(0))
    assert x.shape[0] == y.shape[0] == 12 and list(frame_of) == [0] * 6 + [1] * 6
    assert np.abs(y[:, 0]).max() <= 0.5 * np.log(1.3) + 1e-9  # the jitter: half a pyramid step
    assert np.abs(y[:, 0]).max() > 0.02  # ... and not none


def test_the_target_is_the_height_a_turned_sign_keeps() -> None:
    """A sign turned toward the camera shows a wider box, not a higher one: the target reads the height."""
    wide = np.array([[100.0, 50.0, 133.0, 80.0], [10.0, 10.0, 94.0, 40.0]])  # a disc 10 % wide, a plate
    upright = upright_boxes(wide, ["DE:237", "DE:1000-32"], {"DE:1000-32": 2.5})
    np.testing.assert_allclose(upright, [[101.5, 50.0, 131.5, 80.0], [14.5, 10.0, 89.5, 40.0]])
    frame = _frames(1)[0]
    centre = (frame.truth.xyxy[:, :2] + frame.truth.xyxy[:, 2:]) / 2
    half = (frame.truth.xyxy[:, 2:] - frame.truth.xyxy[:, :2]) / 2 * [1.1, 1.0]
    widened = LabelledImage(
        "w",
        Boxes(np.hstack([centre - half, centre + half]), frame.truth.scores, frame.truth.labels),
        pixels=frame.rgb(),
    )
    _, y_true, _ = regression_examples(head_model(), [frame], 3, np.random.default_rng(0))
    _, y_wide, _ = regression_examples(head_model(), [widened], 3, np.random.default_rng(0))
    # the windows jitter about the wider box, 10 % larger: the offsets back to the same height 10 % lower
    np.testing.assert_allclose(y_wide[:, 0], y_true[:, 0] - np.log(1.1), atol=1e-9)


def test_the_fit_learns_sizes_from_the_pixels() -> None:
    regressor, record = fit_box_regressor(head_model(), _frames(100), per_box=4)
    before, after = record["held_out_sd_before"], record["held_out_sd_after"]
    assert after[0] < 0.9 * before[0]  # size: what a box distance reads
    assert record["examples"] == 100 * 2 * 4 and record["held_out_frames"] == 20
    # applied to a box 10 % too large around a new sign, the regression shrinks it
    frame = _frames(1, seed=9)[0]
    truth = frame.truth.xyxy[:1]
    centre, half = (truth[:, :2] + truth[:, 2:]) / 2, (truth[:, 2:] - truth[:, :2]) / 2 * 1.1
    large = np.concatenate([centre - half, centre + half], axis=1)
    from geosigns.detect.refine import canvas_features

    model = head_model()
    offsets = regressor.predict(canvas_features(model.net.features, frame.rgb(), box_windows(large), 48))
    moved = apply_offsets(large, offsets)
    assert abs(np.log((moved[0, 2] - moved[0, 0]) / (truth[0, 2] - truth[0, 0]))) < np.log(1.1)


def test_frames_without_usable_boxes_are_a_clear_error() -> None:
    tiny = LabelledImage(
        "t", truth_boxes([((10.0, 10.0, 15.0, 15.0), "DE:237")]), pixels=np.zeros((40, 40, 3), np.uint8)
    )
    empty = LabelledImage("e", Boxes.empty(), pixels=np.zeros((40, 40, 3), np.uint8))
    with pytest.raises(DatasetError, match="none of the 2 frames has a true box of 12 px"):
        regression_examples(head_model(), [tiny, empty], 2, np.random.default_rng(0))
    with pytest.raises(DatasetError, match="too few to hold some out"):
        fit_box_regressor(head_model(), _frames(2), held_out=0.1)


def test_cli_adds_the_regression_and_never_overwrites(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    save_model(head_model(), tmp_path / "model")
    rows = ["image,x1,y1,x2,y2,class"]
    for frame in _frames(30):
        cv2.imwrite(str(tmp_path / f"{frame.name}.png"), cv2.cvtColor(frame.rgb(), cv2.COLOR_RGB2BGR))
        rows += [f"{frame.name}.png," + ",".join(f"{v:.2f}" for v in b) + ",DE:237" for b in frame.truth.xyxy]
    (tmp_path / "boxes.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    args = [
        "train",
        "box-regression",
        "--boxes",
        str(tmp_path / "boxes.csv"),
        "--model",
        str(tmp_path / "model"),
    ]
    run = CliRunner().invoke(cli, [*args, "--per-box", "2", "-o", str(tmp_path / "out")])
    assert run.exit_code == 0, run.output
    assert "held-out size error" in run.output
    model = load_model(tmp_path / "out")
    assert model.box_regressor is not None
    assert model.provenance["box_regression"]["frames"] == 30
    assert model.provenance["box_regression"]["boxes"] == str(tmp_path / "boxes.csv")
    assert model.provenance["box_regression"]["git_revision"] == git_revision()  # the fit's, not the base's
    assert "t_c stay as tuned on the boxes before this regression; pass --validation" in run.output
    # t_c re-tuned on the boxes the regression moves (they had stayed as tuned on the boxes before it)
    calls: list[int] = []
    refine = detector.refine
    monkeypatch.setattr(detector, "refine", lambda *a: calls.append(1) or refine(*a))
    shutil.copy(tmp_path / "boxes.csv", tmp_path / "validation.csv")  # frames of their own, for the test
    validation = ["--validation", str(tmp_path / "validation.csv"), "--t-c-beta", "1.5"]
    tuned = CliRunner().invoke(cli, [*args, "--per-box", "2", *validation, "-o", str(tmp_path / "tuned")])
    assert tuned.exit_code == 0, tuned.output
    assert "; t_c DE:237" in tuned.output and len(calls) == 30  # each validation frame's final boxes
    retuned = load_model(tmp_path / "tuned").provenance["box_regression"]["retuned"]
    assert retuned["t_c_beta"] == 1.5 and retuned["validation"] == str(tmp_path / "validation.csv")
    assert retuned["thresholds"]["DE:237"]["t_c"] == pytest.approx(
        load_model(tmp_path / "tuned").thresholds["DE:237"], abs=1e-4
    )
    again = CliRunner().invoke(cli, [*args, "-o", str(tmp_path / "out")])
    assert again.exit_code == 1 and "exists; pass --force" in again.output
    (tmp_path / "bad.csv").write_text("image,x1,y1\n", encoding="utf-8")
    bad = CliRunner().invoke(
        cli, ["train", "box-regression", "--boxes", str(tmp_path / "bad.csv"), "-o", str(tmp_path / "b")]
    )
    assert bad.exit_code == 1 and "lacks column(s)" in bad.output and "Traceback" not in bad.output
    assert not (tmp_path / "b").exists()
