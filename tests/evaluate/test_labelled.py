from pathlib import Path

import numpy as np

from geosigns.config import DetectConfig
from geosigns.detect.model import load_model
from geosigns.evaluate.detection import truth_boxes
from geosigns.evaluate.labelled import SCORE_TABLE_HEADER, LabelledImage, score_sets, score_table


def test_score_sets_leaves_an_empty_set_out(model_path: Path) -> None:
    model = load_model(model_path)
    blank = LabelledImage("blank", truth_boxes([]), pixels=np.full((96, 160, 3), 128, np.uint8))
    scores = score_sets(model, {"empty": ([], DetectConfig()), "blank": ([blank], DetectConfig())})
    assert list(scores) == ["blank"]
    assert scores["blank"]["false_boxes_per_image"] == scores["blank"]["false_boxes_all_classes"]
    assert scores["blank"]["seconds_per_image"] >= 0
    assert scores["blank"]["box_height"]["boxes"] == 0  # no true box to match
    # the report's table leaves the empty set out too, for every model (it used to raise KeyError)
    sizes = {"empty": {"images": 0, "boxes": 0}, "blank": {"images": 1, "boxes": 0}}
    rows = score_table(sizes, {"new": scores, "baseline": scores}, ("baseline", "new", "absent"))
    assert rows[: len(SCORE_TABLE_HEADER)] == list(SCORE_TABLE_HEADER)
    assert [r.split(" | ")[:4] for r in rows[len(SCORE_TABLE_HEADER) :]] == [
        ["| blank", "1", "0", "baseline"],
        ["| blank", "1", "0", "new"],
    ]


def test_a_box_outside_its_image_is_an_error_naming_it(tmp_path: Path) -> None:
    # a CSV of other (or other-sized) frames: training would learn from windows that hold no sign
    import cv2
    import pytest

    from geosigns.errors import DatasetError

    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), np.zeros((270, 480, 3), np.uint8))
    inside = LabelledImage("frame.png", truth_boxes([([10.0, 10.0, 40.0, 40.0], "DE:237")]), path=path)
    assert inside.rgb().shape == (270, 480, 3)
    outside = LabelledImage("frame.png", truth_boxes([([5000.0, 10.0, 5030.0, 40.0], "DE:237")]), path=path)
    with pytest.raises(
        DatasetError, match=r"box \[5000.0, 10.0, 5030.0, 40.0\] of image frame.png lies outside"
    ):
        outside.rgb()


def test_an_image_declaring_more_pixels_than_opencv_decodes_is_unreadable(tmp_path: Path) -> None:
    import cv2
    import pytest

    from geosigns.errors import DatasetError
    from geosigns.images import decode_image

    _, jpeg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    data = bytearray(jpeg.tobytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5 : sof + 9] = (60000).to_bytes(2, "big") * 2  # height and width 60000
    with pytest.raises(DatasetError, match=r"cannot read image big\.jpg"):
        decode_image(bytes(data), "big.jpg")
