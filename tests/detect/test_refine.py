"""Box regression at run time: offsets move boxes as trained, the model file keeps the regression."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from detector_fixtures import head_model
from safetensors import safe_open
from safetensors.torch import save_file

from geosigns.detect.boxes import Boxes
from geosigns.detect.fcn import feature_dim
from geosigns.detect.features import output_size
from geosigns.detect.model import MODEL_FILE, DetectorModel, load_model, save_model
from geosigns.detect.refine import (
    CANVAS_PX,
    MAX_LOG_STEP,
    BoxRegressor,
    apply_offsets,
    box_windows,
    regress_boxes,
)
from geosigns.errors import ModelFileError
from geosigns.train.box_regression import offsets_to


def _regressor(bias: tuple[float, float, float]) -> BoxRegressor:
    width = feature_dim(False) * output_size(CANVAS_PX) ** 2
    return BoxRegressor(np.zeros((3, width), np.float32), np.array(bias, np.float32))


def test_offsets_to_and_apply_offsets_are_inverse() -> None:
    rng = np.random.default_rng(0)
    centre = rng.uniform(50, 150, (20, 2))
    side = rng.uniform(15, 80, (20, 1))
    truth = np.concatenate([centre - side / 2, centre + side / 2], axis=1)
    detected = truth * rng.uniform(0.95, 1.05, truth.shape)  # off in size and place
    back = apply_offsets(detected, offsets_to(truth, box_windows(detected)))
    # square boxes come back exactly; a detected box keeps its own aspect, so compare the longer side
    assert np.allclose((back[:, :2] + back[:, 2:]) / 2, centre)
    assert np.allclose((back[:, 2:] - back[:, :2]).max(axis=1), side[:, 0])


def test_a_plate_keeps_its_aspect() -> None:
    plate = np.array([[100.0, 100.0, 160.0, 120.0]])  # 3:1
    moved = apply_offsets(plate, np.array([[np.log(1.1), 0.0, 0.0]]))
    assert moved[0, 2] - moved[0, 0] == pytest.approx(66.0)
    assert moved[0, 3] - moved[0, 1] == pytest.approx(22.0)


def test_predictions_are_clipped_to_one_pyramid_step() -> None:
    far = _regressor((2.0, -1.0, 1.0)).predict(
        np.zeros((1, feature_dim(False) * output_size(CANVAS_PX) ** 2))
    )
    assert far[0, 0] == pytest.approx(MAX_LOG_STEP)
    assert far[0, 1] == pytest.approx(-0.25)
    assert far[0, 2] == pytest.approx(0.25)


def test_regress_boxes_applies_the_regression_and_keeps_scores() -> None:
    model = head_model(_regressor((np.log(1.2), 0.1, 0.0)))
    assert model.box_regressor is not None
    image = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    boxes = Boxes(
        np.array([[40.0, 40.0, 70.0, 70.0], [150.0, 100.0, 170.0, 125.0]]),
        np.array([0.9, 0.5]),
        np.array(["DE:237", "DE:240"], object),
    )  # the second partly outside the image
    out = regress_boxes(boxes, image, model.net.features, model.box_regressor)
    assert np.allclose(out.xyxy[0], [40 - 3 + 4, 37, 73 + 4, 73])  # 30 px -> 36 px, moved 0.1 window (40 px)
    assert np.array_equal(out.scores, boxes.scores) and list(out.labels) == list(boxes.labels)
    assert len(regress_boxes(Boxes.empty(), image, model.net.features, model.box_regressor)) == 0


def test_model_file_keeps_the_regression(tmp_path: Path) -> None:
    model = head_model(_regressor((0.05, 0.01, -0.02)))
    save_model(model, tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert back.box_regressor is not None
    assert back.box_regressor.canvas_px == CANVAS_PX
    assert np.allclose(back.box_regressor.bias, [0.05, 0.01, -0.02])
    assert load_model(_save(head_model(None), tmp_path / "plain")).box_regressor is None


def _save(model: DetectorModel, path: Path) -> Path:
    save_model(model, path)
    return path


def test_a_regression_of_the_wrong_width_is_a_damagedhead_model(tmp_path: Path) -> None:
    save_model(head_model(_regressor((0.0, 0.0, 0.0))), tmp_path / "m")
    target = tmp_path / "m" / MODEL_FILE
    with safe_open(str(target), framework="pt") as f:
        metadata = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (a safetensors handle, not a dict)
    tensors["box_regression.weight"] = tensors["box_regression.weight"][:, :100].contiguous()
    save_file(tensors, str(target), metadata=metadata)
    with pytest.raises(ModelFileError, match="box regression reads 100 features"):
        load_model(tmp_path / "m")


def test_a_regressor_of_the_wrong_shape_is_refused() -> None:
    with pytest.raises(ValueError, match="box regression must be"):
        BoxRegressor(np.zeros((2, 10), np.float32), np.zeros(3, np.float32))


def test_the_detector_refines_only_with_a_regression() -> None:
    from geosigns.detect.detector import refine

    image = np.zeros((100, 100, 3), np.uint8)
    boxes = Boxes(np.array([[30.0, 30.0, 60.0, 60.0]]), np.array([0.9]), np.array(["DE:237"], object))
    assert refine(head_model(None), image, boxes) is boxes
    moved = refine(head_model(_regressor((0.0, 0.0, 0.1))), image, boxes)
    assert np.allclose(moved.xyxy, [[30.0, 34.0, 60.0, 64.0]])
