from pathlib import Path

import numpy as np

from geosigns.config import DetectConfig
from geosigns.detect.model import load_model
from geosigns.evaluate.detection import truth_boxes
from geosigns.evaluate.labelled import LabelledImage, score_sets


def test_score_sets_leaves_an_empty_set_out(model_path: Path) -> None:
    model = load_model(model_path)
    blank = LabelledImage("blank", truth_boxes([]), pixels=np.full((96, 160, 3), 128, np.uint8))
    scores = score_sets(model, {"empty": ([], DetectConfig()), "blank": ([blank], DetectConfig())})
    assert list(scores) == ["blank"]
    assert scores["blank"]["false_boxes_per_image"] == scores["blank"]["false_boxes_all_classes"]
    assert scores["blank"]["seconds_per_image"] >= 0
