"""Candidate boxes, NMS, the parts bonus, the parts suppression and the per-class thresholds."""

from __future__ import annotations

import numpy as np
import pytest

from geosigns.detect.boxes import (
    Boxes,
    add_part_bonus,
    candidates,
    nms,
    select_boxes,
    suppress_parts,
    vote_boxes,
)
from geosigns.detect.fcn import ScaleMap


def _boxes(rows: list[tuple[float, float, float, float, float, str]]) -> Boxes:
    return Boxes(
        np.array([r[:4] for r in rows], float),
        np.array([r[4] for r in rows]),
        np.array([r[5] for r in rows], object),
    )


def test_window_maps_to_the_sign_box_in_original_pixels() -> None:
    values = np.zeros((2, 5, 6), np.float32)
    values[0, 2, 3] = 0.9  # window at row 2, column 3 of the map
    values[1, 0, 0] = 0.1  # below t_min
    boxes = candidates([ScaleMap(values, 0.5, 0.5)], {0: "DE:237", 1: "DE:240"}, t_min=0.2)
    # at scale 0.5 the window is 64 px wide and starts at (3·4/0.5, 2·4/0.5) = (24, 16); the sign is its
    # central 75 %: 48 px around the centre (56, 48)
    np.testing.assert_allclose(boxes.xyxy, [[32, 24, 80, 72]])
    assert boxes.labels.tolist() == ["DE:237"] and boxes.scores[0] == pytest.approx(0.9)


def test_nms_keeps_the_best_of_overlapping_boxes() -> None:
    boxes = _boxes([(0, 0, 10, 10, 0.5, "a"), (1, 1, 11, 11, 0.9, "a"), (50, 50, 60, 60, 0.3, "a")])
    kept = nms(boxes, 0.5)
    assert sorted(kept.scores.tolist()) == [0.3, 0.9]


def test_part_bonus_adds_a_fifth_of_the_part_score_divided_by_the_number_of_parts() -> None:
    boxes = _boxes(
        [(0, 0, 10, 10, 0.5, "DE:240"), (2, 2, 10, 10, 0.8, "DE:237"), (40, 40, 50, 50, 0.9, "DE:237")]
    )
    out = add_part_bonus(boxes, {"DE:240": ("DE:237", "DE:239")})
    # one of two parts found (IoU 0.64 > 0.2): +0.8·0.2/2; the far 237 box does not count
    assert out.scores.tolist() == pytest.approx([0.5 + 0.08, 0.8, 0.9])


def test_select_applies_class_thresholds_after_global_nms() -> None:
    boxes = _boxes([(0, 0, 10, 10, 0.6, "x"), (0, 0, 10, 10, 0.7, "y"), (30, 30, 40, 40, 0.4, "x")])
    out = select_boxes(boxes, {}, class_nms_iou=0.5, nms_iou=0.5, thresholds={"x": 0.3, "y": 0.8})
    # y wins the overlap globally but misses its threshold; the far x box passes
    assert out.labels.tolist() == ["x"] and out.scores.tolist() == [0.4]


PARTS = {"DE:240": ("DE:237", "DE:239"), "DE:242.1": ("DE:239",)}


def test_a_part_inside_its_sign_is_the_signs_pictogram_and_goes() -> None:
    # the 239 pictogram in a 240 sign: 0.6× its size, IoU 0.36 (survives a global NMS at 0.5), inside it
    sign = (0.0, 0.0, 50.0, 50.0, 0.9, "DE:240")
    pictogram = (10.0, 5.0, 40.0, 35.0, 0.85, "DE:239")
    elsewhere = (100.0, 0.0, 130.0, 30.0, 0.95, "DE:239")  # a real 239 on its own
    out = suppress_parts(_boxes([sign, pictogram, elsewhere]), PARTS)
    assert sorted(out.labels.tolist()) == ["DE:239", "DE:240"] and 0.85 not in out.scores.tolist()
    # a part scoring higher than its would-be container stays (a real sign, a weak false container)
    strong = (10.0, 5.0, 40.0, 35.0, 0.95, "DE:239")
    assert len(suppress_parts(_boxes([sign, strong]), PARTS)) == 2
    # only declared parts go: a 237 inside a 242.1 box is not its pictogram
    other = (10.0, 5.0, 40.0, 35.0, 0.85, "DE:237")
    assert len(suppress_parts(_boxes([(0.0, 0.0, 50.0, 50.0, 0.9, "DE:242.1"), other]), PARTS)) == 2
    # half outside is not inside
    beside = (30.0, 5.0, 60.0, 35.0, 0.85, "DE:239")
    assert len(suppress_parts(_boxes([sign, beside]), PARTS)) == 2


def test_select_boxes_drops_pictograms_after_the_bonus() -> None:
    # the bonus lifts the container above its pictogram, which then goes; the global NMS alone keeps both
    sign = (0.0, 0.0, 50.0, 50.0, 0.8, "DE:240")
    pictogram = (10.0, 5.0, 40.0, 35.0, 0.82, "DE:239")
    out = select_boxes(
        _boxes([sign, pictogram]), PARTS, class_nms_iou=0.5, nms_iou=0.5, part_suppression=True
    )
    assert out.labels.tolist() == ["DE:240"]
    assert out.scores[0] == pytest.approx(0.8 + 0.82 * 0.2 / 2)
    assert len(select_boxes(_boxes([sign, pictogram]), PARTS, class_nms_iou=0.5, nms_iou=0.5)) == 2  # off
    both = select_boxes(_boxes([sign, pictogram]), {}, class_nms_iou=0.5, nms_iou=0.5, part_suppression=True)
    assert len(both) == 2


def test_select_boxes_without_the_parts_bonus_keeps_the_scores() -> None:
    sign = (0.0, 0.0, 50.0, 50.0, 0.8, "DE:240")
    pictogram = (10.0, 5.0, 40.0, 35.0, 0.82, "DE:239")
    out = select_boxes(_boxes([sign, pictogram]), PARTS, class_nms_iou=0.5, nms_iou=0.5, part_bonus=False)
    assert sorted(out.scores.tolist()) == [0.8, 0.82]
    # without the bonus the pictogram outscores its sign, so the suppression keeps it
    kept = select_boxes(
        _boxes([sign, pictogram]),
        PARTS,
        class_nms_iou=0.5,
        nms_iou=0.5,
        part_suppression=True,
        part_bonus=False,
    )
    assert len(kept) == 2


def test_box_voting_averages_the_overlapping_windows_of_the_class_in_log_size() -> None:
    kept = _boxes([(0, 0, 26, 26, 0.9, "a")])
    cands = _boxes(
        [
            (0, 0, 26, 26, 0.9, "a"),  # the kept window itself
            (2, 2, 22, 22, 0.9, "a"),  # the next pyramid step down, same centre-ish
            (1, 1, 21, 21, 0.9, "b"),  # another class: no vote
            (60, 60, 86, 86, 0.9, "a"),  # elsewhere: no vote
        ]
    )
    out = vote_boxes(kept, cands)
    side = np.exp((np.log(26) + np.log(20)) / 2)
    centre = (13 + 12) / 2
    lo, hi = centre - side / 2, centre + side / 2
    np.testing.assert_allclose(out.xyxy, [[lo, lo, hi, hi]])
    assert out.scores.tolist() == [0.9] and out.labels.tolist() == ["a"]
    # weights are the scores: a weak neighbour moves the box less
    weak = vote_boxes(kept, _boxes([(0, 0, 26, 26, 0.9, "a"), (2, 2, 22, 22, 0.1, "a")]))
    weak_side = np.exp(0.9 * np.log(26) + 0.1 * np.log(20))
    weak_centre = 0.9 * 13 + 0.1 * 12
    lo, hi = weak_centre - weak_side / 2, weak_centre + weak_side / 2
    np.testing.assert_allclose(weak.xyxy, [[lo, lo, hi, hi]])


def test_box_voting_aspects_and_scales_are_rules_of_select_boxes() -> None:
    cands = _boxes([(0, 0, 26, 26, 0.9, "a"), (2, 2, 22, 22, 0.8, "a")])
    plain = select_boxes(cands, {}, class_nms_iou=0.5, nms_iou=0.5)
    assert plain.xyxy.tolist() == [[0, 0, 26, 26]]  # NMS keeps the best window as it is
    voted = select_boxes(cands, {}, class_nms_iou=0.5, nms_iou=0.5, box_voting=True)
    assert voted.xyxy[0, 2] - voted.xyxy[0, 0] < 26
    scaled = select_boxes(cands, {}, class_nms_iou=0.5, nms_iou=0.5, box_scales={"a": 0.5, "b": 2.0})
    np.testing.assert_allclose(scaled.xyxy, [[6.5, 6.5, 19.5, 19.5]])
    # a 4:3 plate keeps its width and loses height; a 3:4 sign the other way; unlisted classes stay square
    wide = select_boxes(cands, {}, class_nms_iou=0.5, nms_iou=0.5, box_aspects={"a": 4 / 3})
    np.testing.assert_allclose(wide.xyxy, [[0, 3.25, 26, 22.75]])
    tall = select_boxes(cands, {}, class_nms_iou=0.5, nms_iou=0.5, box_aspects={"a": 0.75})
    np.testing.assert_allclose(tall.xyxy, [[3.25, 0, 22.75, 26]])
    other = select_boxes(cands, {}, class_nms_iou=0.5, nms_iou=0.5, box_aspects={"b": 0.75})
    assert other.xyxy.tolist() == [[0, 0, 26, 26]]
