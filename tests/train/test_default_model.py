from pathlib import Path

import numpy as np

from geosigns.evaluate.detection import truth_boxes
from geosigns.evaluate.labelled import LabelledImage
from geosigns.train.default_model import SharedData, resized_frames


def test_resized_frames_scale_the_boxes_with_the_pixels() -> None:
    rgb = np.zeros((80, 136, 3), np.uint8)
    rgb[20:40, 68:102] = 255  # a white block where the box is
    frame = LabelledImage("f", truth_boxes([((68, 20, 102, 40), "sign")]), pixels=rgb)
    (big,) = resized_frames([frame], (192, 108))
    assert big.rgb().shape == (108, 192, 3)
    assert big.name == "f@192x108"
    np.testing.assert_allclose(big.truth.xyxy, [[96, 27, 144, 54]])
    assert list(big.truth.labels) == ["sign"]
    x1, y1, x2, y2 = big.truth.xyxy[0].astype(int)
    assert big.rgb()[y1 + 2 : y2 - 2, x1 + 2 : x2 - 2].min() == 255  # the box still lies on the block
    assert big.rgb()[: y1 - 2].max() == 0


def test_resized_frames_keep_a_sign_free_frame_sign_free() -> None:
    frame = LabelledImage("empty", truth_boxes([]), pixels=np.zeros((8, 16, 3), np.uint8))
    (big,) = resized_frames([frame], (32, 16))
    assert len(big.truth) == 0 and big.truth.xyxy.shape == (0, 4)


def test_skip_line_names_what_is_missing_and_is_none_when_all_is_there(tmp_path: Path) -> None:
    shared = SharedData(tmp_path)
    line = shared.skip_line()
    assert line is not None and line.startswith("skip: shared data not found")
    assert "gt.txt" in line and "Train.csv" in line
    for needed in shared.missing():
        needed.parent.mkdir(parents=True, exist_ok=True)
        needed.mkdir() if needed.suffix == "" else needed.write_text("")
    assert shared.missing() == [] and shared.skip_line() is None
