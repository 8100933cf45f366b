"""VOC matching, AP and the best-F1 threshold that training and benchmarks share."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from geosigns.detect.boxes import Boxes
from geosigns.evaluate.detection import (
    average_precision,
    best_f1_threshold,
    box_fit,
    final_average_precision,
    height_error,
    rank_class,
    score_detections,
    truth_boxes,
)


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
    # F-beta: weighing precision (beta 0.5) keeps only the sure first box; weighing recall does not move it
    assert best_f1_threshold(ranked, beta=0.5) == (pytest.approx(0.9), pytest.approx(1.25 * 0.5 / 0.75))
    assert best_f1_threshold(ranked, beta=3.0)[0] == pytest.approx(0.7)
    # detect's final boxes: cut at 0.8 only the first true box is left (recall 0.5); at t_min, the curve
    assert final_average_precision(ranked, 0.8) == pytest.approx(0.5)
    assert final_average_precision(ranked, 0.0) == pytest.approx(average_precision(ranked))
    kept = [d.take(np.flatnonzero(d.scores >= 0.8)) for d in det]  # the same as ranking the kept boxes
    assert final_average_precision(ranked, 0.8) == pytest.approx(
        average_precision(rank_class(kept, truth, "c"))
    )
    assert np.isnan(average_precision(rank_class(det, [Boxes.empty()], "c")))


def test_height_error_scores_the_boxes_at_t_c_that_match_their_class() -> None:
    truth = truth_boxes([((0.0, 0.0, 20.0, 20.0), "A"), ((50.0, 0.0, 70.0, 20.0), "B")])
    found = Boxes(
        np.array(
            [[0.0, 0.0, 20.0, 22.0], [50.0, 0.0, 70.0, 18.0], [50.0, 0.0, 70.0, 20.0], [0, 0, 20, 20.0]]
        ),
        np.array([0.9, 0.9, 0.3, 0.9]),
        np.array(["A", "B", "B", "B"], dtype=object),  # the last: class B on the A sign, matches nothing
    )
    out = height_error([found], [truth], {"A": 0.5, "B": 0.5})  # the 0.3 box is below t_c
    assert out["boxes"] == 2
    assert out["bias"] == pytest.approx(round((np.log(1.1) + np.log(0.9)) / 2, 4))
    assert out["rms"] == pytest.approx(round(float(np.sqrt((np.log(1.1) ** 2 + np.log(0.9) ** 2) / 2)), 4))
    assert height_error([found], [truth], {}) == {"boxes": 0, "bias": None, "spread": None, "rms": None}


def test_boxes_of_equal_score_are_one_step_of_the_curve() -> None:
    """A true and a false box tied at the top: their order of arrival had given AP 1.0 or 0.5."""
    truth = [_boxes([(0, 0, 10, 10, 1, "c")]), Boxes.empty()]
    hit, miss = _boxes([(0, 0, 10, 10, 1.0, "c")]), _boxes([(0, 0, 10, 10, 1.0, "c")])
    one_way = average_precision(rank_class([hit, miss], truth, "c"))
    other_way = average_precision(rank_class([miss, hit], [truth[1], truth[0]], "c"))
    assert one_way == other_way == pytest.approx(0.5)  # precision 1/2 at recall 1


def test_precision_counts_the_false_boxes_of_classes_without_truth() -> None:
    truth = [_boxes([(0, 0, 10, 10, 1, "a")])]
    det = [
        _boxes([(0, 0, 10, 10, 0.9, "a"), *[(40 + 20 * k, 0, 50 + 20 * k, 10, 0.9, "b") for k in range(3)]])
    ]
    scored = score_detections(det, truth, ["a", "b"], {"a": 0.5, "b": 0.5})
    assert scored["map"] == 1.0 and scored["recall"] == 1.0  # b has no truth: no AP
    assert scored["precision"] == pytest.approx(0.25) and scored["false_positives_per_image"] == 3.0


def test_a_duplicate_box_on_one_sign_is_no_second_height() -> None:
    truth = truth_boxes([((0.0, 0.0, 20.0, 20.0), "A")])
    found = Boxes(
        np.array([[0.0, 0.0, 20.0, 22.0], [0.0, 0.0, 20.0, 16.0]]),
        np.array([0.9, 0.8]),
        np.array(["A", "A"], dtype=object),  # the second: a duplicate AP counts as a false box
    )
    out = height_error([found], [truth], {"A": 0.5})
    assert out["boxes"] == 1 and out["bias"] == pytest.approx(round(np.log(1.1), 4))


def test_box_fit_of_boxes_that_match_nothing_is_empty_and_quiet() -> None:
    """No validation box matched (a model that finds nothing yet): numpy had warned 'Mean of empty slice'
    onto the terminal of `train finetune`."""
    far = Boxes(np.array([[100.0, 100, 120, 120]]), np.array([0.9]), np.array(["DE:237"], object))
    truth = truth_boxes([((0, 0, 20, 20), "DE:237")])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit = box_fit([far, far], [truth, truth])
    assert fit.n_matched == 0 and np.isnan(fit.mean_iou) and fit.log_side_ratio.shape == (0, 2)
