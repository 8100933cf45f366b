"""VOC matching, AP and the best-F1 threshold that training and benchmarks share."""

from __future__ import annotations

import numpy as np
import pytest

from geosigns.detect.boxes import Boxes
from geosigns.evaluate.detection import average_precision, best_f1_threshold, rank_class


def _boxes(rows: list[tuple[float, float, float, float, float, str]]) -> Boxes:
    return Boxes(
        np.array([r[:4] for r in rows], float),
        np.array([r[4] for r in rows]),
        np.array([r[5] for r in rows], object),
    )


def test_ap_and_best_f1_threshold_on_a_known_ranking() -> None:
    truth = [_boxes([(0, 0, 10, 10, 1, "c"), (20, 20, 30, 30, 1, "c")])]
    det = [
        _boxes(
            [
                (0, 0, 10, 10, 0.9, "c"),
                (50, 50, 60, 60, 0.8, "c"),
                (20, 20, 30, 31, 0.7, "c"),
                (0, 0, 10, 10, 0.6, "c"),
            ]
        )
    ]
    ranked = rank_class(det, truth, "c")
    assert ranked.true_positive.tolist() == [True, False, True, False]  # the duplicate is a false positive
    # precision 1 up to recall 0.5, then 2/3 at recall 1
    assert average_precision(ranked) == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)
    threshold, f1 = best_f1_threshold(ranked)
    assert threshold == pytest.approx(0.7) and f1 == pytest.approx(0.8)
    assert np.isnan(average_precision(rank_class(det, [Boxes.empty()], "c")))
