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
