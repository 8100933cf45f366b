"""Per-class t_c by F1: on validation boxes, on held-out patches, and the documented fallback."""

from __future__ import annotations

import numpy as np
import pytest
from detector_fixtures import random_feature_net, tiny_catalogue

from geosigns.detect.boxes import Boxes
from geosigns.detect.fcn import LinearHead
from geosigns.detect.model import DetectorModel
from geosigns.evaluate.detection import Ranked, truth_boxes
from geosigns.evaluate.labelled import LabelledImage
from geosigns.train.thresholds import (
    FALLBACK_DEFAULT,
    FALLBACK_MEDIAN,
    FALLBACK_POOLED,
    NMS_CHOICES,
    PART_BONUS_CHOICES,
    SHRINK_BOXES,
    cap_false_boxes,
    holdout_split,
    mean_average_precision,
    sign_free_indices,
    thresholds_from_ranked,
    tune_box_fit,
    tune_box_rules,
    tune_on_detections,
    tune_on_patches,
    tune_thresholds,
    validation_groups,
)


def _boxes(rows: list[tuple[float, float, float, float, float, str]]) -> Boxes:
    if not rows:
        return Boxes.empty()
    return Boxes(
        np.array([r[:4] for r in rows], float),
        np.array([r[4] for r in rows], float),
        np.array([r[5] for r in rows], object),
    )


def _truth(rows: list[tuple[float, float, float, float, str]]) -> Boxes:
    return _boxes([(*r[:4], 1.0, r[4]) for r in rows])


def test_f1_on_validation_gives_the_expected_cuts_and_the_fallback() -> None:
    # A: scores 0.9 (hit), 0.8 (miss), 0.7 (hit), 0.3 (miss) for 2 true boxes:
    #    cut 0.9 -> F1 2/3, cut 0.7 -> P 2/3 R 1 F1 0.8 (best), cut 0.3 -> F1 2/3
    # B: 0.6 (hit), 0.95 (miss), 1 true box: cut 0.6 -> F1 2/3 beats 0.95 -> F1 0
    # C: one true box, only a far-away detection: never correct -> the median of A and B
    # D: no validation truth at all -> the median too
    truths = [
        _truth([(0, 0, 10, 10, "A"), (50, 50, 60, 60, "B"), (0, 50, 10, 60, "C")]),
        _truth([(20, 20, 30, 30, "A")]),
    ]
    detections = [
        _boxes([(0, 0, 10, 10, 0.9, "A"), (70, 0, 80, 10, 0.8, "A"), (50, 50, 60, 60, 0.6, "B")]),
        _boxes(
            [
                (20, 20, 30, 30, 0.7, "A"),
                (90, 90, 99, 99, 0.3, "A"),
                (0, 0, 9, 9, 0.95, "B"),
                (80, 80, 90, 90, 0.5, "C"),
                (5, 5, 15, 15, 0.4, "D"),
            ]
        ),
    ]
    t = tune_on_detections(detections, truths, ["A", "B", "C", "D"], shrink_boxes=0.0)
    assert t.values["A"] == pytest.approx(0.7) and t.f1["A"] == pytest.approx(0.8)
    assert t.values["B"] == pytest.approx(0.6) and t.f1["B"] == pytest.approx(2 / 3)
    assert t.values["C"] == pytest.approx(0.65) and t.values["D"] == pytest.approx(0.65)
    assert t.source["A"] == t.source["B"] == "validation"
    assert t.source["C"].startswith(FALLBACK_MEDIAN) and "never scored correctly" in t.source["C"]
    assert t.source["D"].startswith(FALLBACK_MEDIAN) and "no truth" in t.source["D"]
    assert np.isnan(t.ap["D"]) and t.mean_ap == pytest.approx(np.mean([t.ap[c] for c in "ABC"]))
    # the box rules' score: the same mean AP without choosing t_c; NaN on frames without truth
    assert mean_average_precision(detections, truths, list("ABCD")) == pytest.approx(t.mean_ap)
    assert 0 < t.mean_ap < 1
    assert np.isnan(mean_average_precision(detections[:1], [_truth([])], list("ABCD")))
    record = t.record()
    assert record["A"] == {"t_c": 0.7, "f1": 0.8, "ap": round(t.ap["A"], 4), "source": "validation"}
    assert record["D"]["f1"] is None
    # the default rule shrinks each class's cut toward the pooled one: all 8 boxes ranked together
    # (0.95 B miss, 0.9 A hit, 0.8 A miss, 0.7 A hit, 0.6 B hit, 0.5 C, 0.4 D, 0.3 A; 4 true boxes) have
    # their best F1 (2/3) at 0.6; A (2 boxes) weighs 2 / (2 + 20)
    d = tune_on_detections(detections, truths, ["A", "B", "C", "D"])
    w = 2 / (2 + SHRINK_BOXES)
    assert d.values["A"] == pytest.approx(w * 0.7 + (1 - w) * 0.6) and d.f1["A"] == pytest.approx(0.8)
    assert d.values["B"] == pytest.approx(0.6)  # its own cut is the pooled one
    # the fallback is the rule at n = 0: the pooled cut, for a class never scored correctly and one
    # without truth alike
    assert d.values["C"] == d.values["D"] == pytest.approx(0.6)
    assert d.source["C"] == f"{FALLBACK_POOLED} (never scored correctly)"
    assert d.source["D"] == f"{FALLBACK_POOLED} (no truth)"
    assert d.source["A"] == f"validation (shrunk to the pooled cut, {SHRINK_BOXES:g} boxes)"
    # a class with many boxes keeps (nearly) its own cut
    many = thresholds_from_ranked(
        {
            "A": Ranked(np.array([0.9, 0.5]), np.array([True, False]), 2000),
            "B": Ranked(np.array([0.2]), np.array([True]), 1),
        },
        "validation",
        0.5,
        SHRINK_BOXES,
    )
    assert many.values["A"] == pytest.approx(0.9, abs=0.01)


def test_false_box_budget_raises_the_class_that_loses_least() -> None:
    # Frame 0 shows an A and a B; frames 1-4 show nothing. A ranks 0.7 (false), 0.55 (false), 0.5 (hit):
    # best F1 cuts at 0.5 (F1 1/2). B ranks 0.65 (false), 0.6 (hit): cut 0.6 (F1 2/3). The three false
    # boxes all lie on the sign-free frames.
    truths = [_truth([(0, 0, 10, 10, "A"), (50, 50, 60, 60, "B")])] + [_truth([])] * 4
    detections = [
        _boxes([(0, 0, 10, 10, 0.5, "A"), (50, 50, 60, 60, 0.6, "B")]),
        _boxes([(0, 0, 9, 9, 0.7, "A")]),
        _boxes([(0, 0, 9, 9, 0.55, "A"), (5, 5, 9, 9, 0.65, "B")]),
        _boxes([]),
        _boxes([]),
    ]
    t = tune_on_detections(detections, truths, ["A", "B"], shrink_boxes=0.0)
    assert t.values == {"A": pytest.approx(0.5), "B": pytest.approx(0.6)}
    # 0.25 per frame allows 1 box: dropping A's 0.55 costs A 1/2 of F1, B's 0.65 costs 2/3 -> A;
    # then A's 0.7 costs nothing more -> A again; one box (B's) is left
    capped = cap_false_boxes(t, detections, truths, budget_per_frame=0.25)
    assert capped.values["A"] > 0.7 and capped.f1["A"] == 0.0
    assert "false-box budget" in capped.source["A"]
    assert capped.values["B"] == pytest.approx(0.6) and capped.source["B"] == "validation"
    assert capped.f1["B"] == t.f1["B"]
    # 0.1 per frame allows none: B goes too
    capped = cap_false_boxes(t, detections, truths, budget_per_frame=0.1)
    assert capped.values["A"] > 0.7 and capped.values["B"] > 0.65 and capped.f1["B"] == 0.0
    # no frame without truth: nothing to price
    assert cap_false_boxes(t, detections[:1], truths[:1], 0.0) == t
    # only the frames named sign-free count: frame 1 alone (A's 0.7) fits a budget of 1 box
    assert cap_false_boxes(t, detections, truths, 1.0, sign_free=[1]) == t


def test_sign_free_frames_are_those_of_sources_without_any_true_box() -> None:
    empty, sign = _truth([]), _truth([(0, 0, 10, 10, "A")])
    validation = [
        LabelledImage("tour/f1", sign),
        LabelledImage("tour/f2", empty),  # may show a sign its truth leaves out: not sign-free
        LabelledImage("free/a", empty),
        LabelledImage("free/b", empty),
    ]
    assert sign_free_indices(validation) == [2, 3]


def test_no_class_tunable_falls_back_to_the_default() -> None:
    t = tune_on_detections([Boxes.empty()], [_truth([(0, 0, 10, 10, "A")])], ["A"], default=0.42)
    assert t.values == {"A": 0.42} and t.source["A"].startswith(FALLBACK_DEFAULT)


def test_held_out_patches_rank_by_class_probability() -> None:
    classes = ("A", "B", "background")
    probs = np.array(
        [[0.9, 0.1, 0.0], [0.6, 0.3, 0.1], [0.7, 0.2, 0.1], [0.2, 0.8, 0.0], [0.1, 0.1, 0.8]], float
    )
    labels = np.array(["A", "A", "background", "B", "background"], object)
    t = tune_on_patches(probs, labels, classes, ["A", "B", "C"])
    # A: 0.9 hit, 0.7 miss, 0.6 hit -> cut 0.6 (P 2/3, R 1, F1 0.8) beats 0.9 (F1 2/3)
    assert t.values["A"] == pytest.approx(0.6) and t.source["A"] == "held-out examples"
    assert t.values["B"] == pytest.approx(0.8) and t.f1["B"] == pytest.approx(1.0)
    assert t.source["C"].startswith(FALLBACK_MEDIAN)  # no column, no held-out patch


def test_holdout_split_takes_a_share_of_every_label_and_keeps_single_examples() -> None:
    labels = np.array(["A"] * 10 + ["B"] * 2 + ["C"] + ["background"] * 50, object)
    held = holdout_split(labels, 0.2, seed=0)
    counts = {c: int(held[labels == c].sum()) for c in ("A", "B", "C", "background")}
    assert counts == {"A": 2, "B": 1, "C": 0, "background": 10}
    assert (holdout_split(labels, 0.2, seed=0) == held).all()
    with pytest.raises(ValueError, match="fraction"):
        holdout_split(labels, 1.0, seed=0)


def test_validation_frames_group_by_their_source_folder() -> None:
    frames = [
        LabelledImage(name, truth_boxes([]), pixels=np.zeros((4, 4, 3), np.uint8))
        for name in ("val/000000", "sim-404/frame_00001.jpg", "val/000001", "single.png", "other.png")
    ]
    assert validation_groups(frames) == {"val": [0, 2], "sim-404": [1], ".": [3, 4]}


@pytest.mark.parametrize("folder", ["", "val/"])
def test_a_frame_without_boxes_beside_frames_with_boxes_is_not_sign_free_however_paths_are_written(
    folder: str,
) -> None:
    """`--false-box-budget`: a folder without any box is what counts as sign-free. A CSV naming its images
    without a folder had made every frame a folder of its own, so a frame whose signs were not listed
    counted its (true) signs' boxes as false ones."""
    pixels = np.zeros((40, 40, 3), np.uint8)
    frames = [
        LabelledImage(f"{folder}scene2.png", truth_boxes([([1, 1, 20, 20], "DE:237")]), pixels=pixels),
        LabelledImage(f"{folder}scene3.png", truth_boxes([]), pixels=pixels),
        LabelledImage("free/street.png", truth_boxes([]), pixels=pixels),
    ]
    assert sign_free_indices(frames) == [2]


def test_box_fit_turns_voting_on_when_it_fits_better_and_removes_the_size_bias_per_class() -> None:
    net, info = random_feature_net()
    classes = ("DE:237", "DE:240", "background")
    head = LinearHead(np.zeros((3, 128), np.float32), np.zeros(3, np.float32))
    model = DetectorModel(net, info, classes, tiny_catalogue(), None, head, combine="head")
    # every DE:237 (side 20) is found by a window 10 % too large (best) and one 1.3× smaller: voting lands
    # near 20 · 1.1 / 1.14 ≈ 19.3, and the class's scale makes up the rest; DE:240 has 8 boxes 20 % too
    # small (a scale of its own); classes with fewer boxes get the median of all
    truths = [
        _truth([(40 * k, 0, 40 * k + 20, 20, "DE:237"), (40 * k, 50, 40 * k + 20, 70, "DE:240")])
        for k in range(8)
    ]
    found = [
        _boxes(
            [
                (40 * k - 1, -1, 40 * k + 21, 21, 0.9, "DE:237"),
                (40 * k + 1.5, 1.5, 40 * k + 18.5, 18.5, 0.8, "DE:237"),
                (40 * k + 2, 52, 40 * k + 18, 68, 0.9, "DE:240"),
            ]
        )
        for k in range(8)
    ]
    tuned, record = tune_box_fit(model, found, truths)
    assert tuned.box_voting and record["box_voting"]
    assert not tuned.box_aspect  # square signs: the aspect changes nothing, so it stays off
    voted = np.exp((0.9 * np.log(22) + 0.8 * np.log(17)) / 1.7)
    assert tuned.box_scales["DE:237"] == pytest.approx(20 / voted, abs=1e-4)
    assert tuned.box_scales["DE:240"] == pytest.approx(20 / 16, abs=1e-4)
    fits = record["box_fit"]
    assert fits["voting=True, aspect=False"]["mean_iou"] > fits["voting=False, aspect=False"]["mean_iou"]
    # too few boxes of a class for a scale of its own: the median of all classes' boxes
    few, _ = tune_box_fit(model, found[:4], truths[:4])
    assert few.box_scales["DE:237"] == few.box_scales["DE:240"]
    # a detector whose kept windows already fit: no voting, no scale
    exact = [
        _boxes([(10 * k, 0, 10 * k + 20, 20, 0.9, "DE:237"), (10 * k + 5, 5, 10 * k + 30, 30, 0.8, "DE:237")])
        for k in range(8)
    ]
    plain, _ = tune_box_fit(
        model, exact, [_truth([(10 * k, 0, 10 * k + 20, 20, "DE:237")]) for k in range(8)]
    )
    assert not plain.box_voting and set(plain.box_scales.values()) == {1.0}


def test_tune_thresholds_keeps_the_box_rules_and_caps_false_boxes(monkeypatch: pytest.MonkeyPatch) -> None:
    net, info = random_feature_net()
    classes = ("DE:237", "DE:240", "background")
    head = LinearHead(np.zeros((3, 128), np.float32), np.zeros(3, np.float32))
    model = DetectorModel(net, info, classes, tiny_catalogue(), None, head, combine="head").with_net(
        nms_iou=0.3, part_bonus=False, part_suppression=True, box_scales={"DE:237": 1.1}
    )
    # a scene with a DE:237 found at 0.8 and a false DE:240 at 0.6; two sign-free frames ("free/")
    # with a DE:240 at 0.7 each
    scene = _truth([(0, 0, 20, 20, "DE:237"), (50, 0, 70, 20, "DE:240")])
    found = [
        _boxes(
            [
                (0, 0, 20, 20, 0.8, "DE:237"),
                (50, 0, 70, 20, 0.65, "DE:240"),
                (80, 80, 99, 99, 0.6, "DE:240"),
            ]
        ),
        _boxes([(5, 5, 25, 25, 0.7, "DE:240")]),
        _boxes([(5, 5, 25, 25, 0.7, "DE:240")]),
    ]
    validation = [
        LabelledImage("val/0", scene),
        LabelledImage("free/a", _truth([])),
        LabelledImage("free/b", _truth([])),
    ]
    monkeypatch.setattr("geosigns.evaluate.labelled.detect_candidates", lambda m, images, cfg: found)
    tuned, t, how = tune_thresholds(model, validation, false_box_budget=0.0, shrink_boxes=0.0)
    assert how == {"false_box_budget": 0.0, "shrink_boxes": 0.0, "t_c_beta": 1.0}
    assert (tuned.nms_iou, tuned.part_bonus, tuned.part_suppression) == (0.3, False, True)
    assert tuned.box_scales == {"DE:237": 1.1}
    # DE:240's cut (0.65, its true box) leaves both sign-free boxes (0.7): a budget of 0 raises it
    assert tuned.thresholds["DE:240"] > 0.7 and "false-box budget" in t.source["DE:240"]
    assert tuned.thresholds["DE:237"] == pytest.approx(t.values["DE:237"]) and t.values["DE:237"] <= 0.8
    free, _, _ = tune_thresholds(model, validation, false_box_budget=None, shrink_boxes=0.0)
    assert free.thresholds["DE:240"] < 0.7  # without the budget: the F1 cut


def test_tune_thresholds_by_f2_keeps_a_sign_f1_gives_up(monkeypatch: pytest.MonkeyPatch) -> None:
    net, info = random_feature_net()
    classes = ("DE:237", "background")
    head = LinearHead(np.zeros((2, 128), np.float32), np.zeros(2, np.float32))
    model = DetectorModel(net, info, classes, tiny_catalogue(), None, head, combine="head")
    # two DE:237, found at 0.8 and 0.5, and three false DE:237 between them: best F1 cuts above the
    # false ones (F1 0.67 against 0.57), best F2 below the second sign (0.77 against 0.56)
    scene = _truth([(0, 0, 20, 20, "DE:237"), (0, 50, 20, 70, "DE:237")])
    found = [
        _boxes(
            [
                (0, 0, 20, 20, 0.8, "DE:237"),
                (0, 50, 20, 70, 0.5, "DE:237"),
                *((40 * k, 100, 40 * k + 20, 120, 0.75 - 0.01 * k, "DE:237") for k in range(3)),
            ]
        )
    ]
    monkeypatch.setattr("geosigns.evaluate.labelled.detect_candidates", lambda m, images, cfg: found)
    validation = [LabelledImage("val/0", scene)]
    f1, _, _ = tune_thresholds(model, validation, false_box_budget=None, shrink_boxes=0.0)
    f2, t2, how = tune_thresholds(model, validation, false_box_budget=None, shrink_boxes=0.0, beta=2.0)
    assert 0.75 < f1.thresholds["DE:237"] <= 0.8
    assert f2.thresholds["DE:237"] <= 0.5 and how["t_c_beta"] == 2.0
    # the record's F1 is the F1 at t_c (2 of 5 boxes right, both signs found: 0.57), not the F2 it won by
    assert t2.record()["DE:237"]["f1"] == pytest.approx(4 / 7, abs=1e-4)


@pytest.mark.parametrize(("choice", "tried"), [("off", {False}), ("on", {True}), ("auto", {True, False})])
def test_box_rules_try_only_the_parts_bonus_choices_given(
    monkeypatch: pytest.MonkeyPatch, choice: str, tried: set[bool]
) -> None:
    net, info = random_feature_net()
    head = LinearHead(np.zeros((3, 128), np.float32), np.zeros(3, np.float32))
    model = DetectorModel(net, info, ("DE:237", "DE:240", "background"), tiny_catalogue(), None, head)
    found = [_boxes([(0, 0, 20, 20, 0.8, "DE:237"), (2, 2, 18, 18, 0.6, "DE:240")])]
    validation = [LabelledImage("val/0", _truth([(0, 0, 20, 20, "DE:237")]))]
    monkeypatch.setattr("geosigns.evaluate.labelled.detect_candidates", lambda m, images, cfg: found)
    tuned, _, record = tune_box_rules(model, validation, bonus_choices=PART_BONUS_CHOICES[choice])
    assert {"part_bonus=True" in rule for rule in record["map_per_rule"]} == tried
    assert len(record["map_per_rule"]) == 2 * len(tried) * len(NMS_CHOICES)
    assert tuned.part_bonus in tried and record["part_bonus_choices"] == list(PART_BONUS_CHOICES[choice])
    with pytest.raises(ValueError, match="bonus_choices"):
        tune_box_rules(model, validation, bonus_choices=())


def test_shrinking_never_lifts_a_class_above_its_best_true_box() -> None:
    """A pooled cut that the parts bonus lifted above 1 (DE:240's boxes with their bicycle) shrank a class
    without parts to t_c 1.016 above its every score: it was never detected, exit 0."""
    ranked = {
        "A": Ranked(np.array([0.87, 0.6]), np.array([True, True]), 2),  # 2 boxes: the pooled cut weighs most
        # lifted true boxes, then false ones above A's: the pooled best cut lies above A's every score
        "B": Ranked(
            np.array([1.15, 1.12, 1.1, 1.08, 0.95, 0.93, 0.92, 0.91]), np.array([True] * 4 + [False] * 4), 4
        ),
    }
    t = thresholds_from_ranked(ranked, "validation", 0.5, shrink_boxes=20.0)
    assert t.values["A"] == pytest.approx(0.87) and t.source["A"].endswith(", kept at its best true box")
    assert t.values["B"] > 1.0 and "kept" not in t.source["B"]
