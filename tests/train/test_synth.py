import csv
import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from geosigns.errors import DatasetError
from geosigns.images import read_image
from geosigns.train import synth

RED = (220, 20, 20)
BLUE = (20, 40, 200)
GREEN = (40, 160, 40)


def disc(colour: tuple[int, int, int], side_px: int = 64) -> synth.Template:
    rgba = np.zeros((side_px, side_px, 4), np.uint8)
    cv2.circle(rgba, (side_px // 2, side_px // 2), side_px // 2 - 1, (*colour, 255), -1)
    return synth.Template("X", rgba)


def plate(colour: tuple[int, int, int]) -> synth.Template:
    rgba = np.zeros((48, 64, 4), np.uint8)
    rgba[...] = (*colour, 255)
    return synth.Template("P", rgba)


def green_background(keep_clear: tuple[synth.BoxXyxy, ...] = ()) -> synth.Background:
    rgb = np.zeros((200, 300, 3), np.uint8)
    rgb[...] = GREEN
    return synth.Background(rgb, keep_clear, "green")


# Effects that change colours switched off, so pixel colours identify what was drawn where.
PLAIN = synth.SynthConfig(
    canvas_px=128,
    sign_width_px=(20.0, 40.0),
    gain=(1.0, 1.0),
    colour_cast=0.0,
    shading=0.0,
    fading=(0.0, 0.0),
    pole_probability=0.0,
    occlusion_probability=0.0,
    motion_blur_probability=0.0,
    defocus_sigma_px=(0.0, 0.0),
    noise_sigma=(0.0, 0.0),
    jpeg_quality=(95, 95),
)


def red_mask(rgb: np.ndarray) -> np.ndarray:
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    return (r > 150) & (g < 90) & (b < 90)


def test_same_seed_same_images_and_a_different_seed_differs() -> None:
    templates = [dataclasses.replace(disc(RED), code="A"), dataclasses.replace(disc(BLUE), code="B")]
    first = list(synth.synthesize(templates, [green_background()], 3, seed=7))
    again = list(synth.synthesize(templates, [green_background()], 3, seed=7))
    other = list(synth.synthesize(templates, [green_background()], 3, seed=8))
    assert [im.placements for im in first] == [im.placements for im in again]
    assert all(np.array_equal(a.rgb, b.rgb) for a, b in zip(first, again, strict=True))
    assert [im.placements for im in first] != [im.placements for im in other]


def test_each_class_gets_exactly_n_labelled_examples() -> None:
    templates = [dataclasses.replace(disc(RED), code="A"), dataclasses.replace(disc(BLUE), code="B")]
    images = list(
        synth.synthesize(templates, [green_background()], 5, seed=1, cfg=PLAIN, distractors=[plate(BLUE)])
    )
    codes = [p.code for im in images for p in im.boxes]
    assert sorted(codes) == ["A"] * 5 + ["B"] * 5
    assert all(im.rgb.shape == (128, 128, 3) for im in images)


def test_box_is_tight_around_the_drawn_sign_and_inside_the_image() -> None:
    cfg = dataclasses.replace(PLAIN, yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0)
    for im in synth.synthesize([disc(RED)], [green_background()], 8, seed=3, cfg=cfg):
        (box,) = im.boxes
        x1, y1, x2, y2 = box.box_xyxy
        assert 0 <= x1 < x2 <= 128 and 0 <= y1 < y2 <= 128
        assert 19 <= x2 - x1 <= 42  # sign_width_px=(20, 40) plus a pixel of resampling either side
        red = red_mask(im.rgb)
        assert red[y1:y2, x1:x2].mean() > 0.6  # a disc fills π/4 ≈ 0.79 of its box
        red[y1:y2, x1:x2] = False
        assert not red.any()  # no sign pixel outside its box


def test_perspective_keeps_the_box_on_the_sign() -> None:
    cfg = dataclasses.replace(PLAIN, yaw_deg=60.0, pitch_deg=20.0, roll_deg=15.0, focal_widths=(1.2, 1.5))
    for im in synth.synthesize([disc(RED)], [green_background()], 8, seed=4, cfg=cfg):
        (box,) = im.boxes
        x1, y1, x2, y2 = box.box_xyxy
        red = red_mask(im.rgb)
        assert red[y1:y2, x1:x2].sum() >= 0.95 * red.sum()
        assert red[y1:y2, x1:x2].mean() > 0.4


def test_signs_never_cover_boxes_that_must_stay_clear() -> None:
    clear = ((0, 0, 150, 200),)  # the left half of the 300×200 frame shows a real sign
    background = green_background(clear)
    scenes = synth.synthesize_scenes([disc(RED)], [background] * 6, (3, 3), seed=5, cfg=PLAIN)
    for im in scenes:
        assert im.boxes, "the right half has room for a sign"
        assert all(p.box_xyxy[0] >= 150 for p in im.placements)
        assert not red_mask(im.rgb)[:, :150].any()


def test_plate_companion_hangs_below_its_main_sign() -> None:
    main = dataclasses.replace(disc(RED), code="M")
    below = dataclasses.replace(plate(BLUE), code="P")
    cfg = dataclasses.replace(
        PLAIN,
        companion_probability=1.0,
        distractor_probability=0.0,
        canvas_px=200,
        sign_width_px=(20.0, 30.0),
    )
    for targets, others in (([main], [below]), ([below], [main])):
        images = list(synth.synthesize(targets, [green_background()], 4, seed=6, cfg=cfg, distractors=others))
        for im in images:
            by_code = {p.code: p for p in im.placements}
            assert set(by_code) == {"M", "P"}
            assert by_code["P"].box_xyxy[1] > by_code["M"].box_xyxy[3]  # the plate starts below the sign
            # companions come from the distractors and are not labelled: counts stay exact
            assert [p.code for p in im.boxes] == [targets[0].code]


def test_degradations_change_pixels_but_not_boxes() -> None:
    noisy = dataclasses.replace(
        PLAIN,
        noise_sigma=(6.0, 6.0),
        motion_blur_probability=1.0,
        motion_blur_px=(4.0, 4.0),
        jpeg_quality=(40, 40),
    )
    plain_im = next(synth.synthesize([disc(RED)], [green_background()], 1, seed=9, cfg=PLAIN))
    noisy_im = next(synth.synthesize([disc(RED)], [green_background()], 1, seed=9, cfg=noisy))
    assert plain_im.placements == noisy_im.placements
    assert np.abs(plain_im.rgb.astype(int) - noisy_im.rgb.astype(int)).mean() > 2.0


def test_write_box_dataset_round_trips(tmp_path: Path) -> None:
    images = list(synth.synthesize([disc(RED)], [green_background()], 3, seed=2, cfg=PLAIN))
    csv_path = synth.write_box_dataset(images, tmp_path / "set")
    with csv_path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(synth.BOX_COLUMNS)
    assert len(rows) == 3
    for row, im in zip(rows, images, strict=True):
        assert (tmp_path / "set" / row["image"]).is_file()
        assert np.array_equal(read_image(tmp_path / "set" / row["image"]), im.rgb)
        assert tuple(int(row[k]) for k in ("x1", "y1", "x2", "y2")) == im.boxes[0].box_xyxy
    assert not list((tmp_path / "set").glob("*.tmp"))


def test_gtsdb_annotations_are_read_with_exclusive_corners(tmp_path: Path) -> None:
    (tmp_path / "gt.txt").write_text("00003.ppm;10;20;30;40;17\n00003.ppm;1;2;3;4;5\n00010.ppm;0;0;9;9;1\n")
    boxes = synth.read_gtsdb_boxes(tmp_path / "gt.txt")
    assert boxes == {3: [((10, 20, 31, 41), 17), ((1, 2, 4, 5), 5)], 10: [((0, 0, 10, 10), 1)]}


@pytest.mark.parametrize("line", ["00001.ppm;1;2;3;4", "x.ppm;1;2;3;4;5", "00001.ppm;1;2;a;4;5"])
def test_malformed_gtsdb_line_names_the_line(tmp_path: Path, line: str) -> None:
    (tmp_path / "gt.txt").write_text(f"00000.ppm;1;2;3;4;5\n{line}\n")
    with pytest.raises(DatasetError, match="line 2"):
        synth.read_gtsdb_boxes(tmp_path / "gt.txt")


def test_gtsdb_backgrounds_skip_frames_with_excluded_classes(tmp_path: Path) -> None:
    for n in (0, 1):
        cv2.imwrite(str(tmp_path / f"{n:05d}.jpg"), np.full((40, 60, 3), 100, np.uint8))
    (tmp_path / "gt.txt").write_text("00000.ppm;1;2;10;12;17\n00001.ppm;5;5;9;9;3\n")
    (kept,) = synth.gtsdb_backgrounds(tmp_path, [0, 1], exclude_classes=[17])
    assert kept.source.endswith("00001.jpg") and kept.keep_clear == ((5, 5, 10, 10),)
    with pytest.raises(DatasetError, match="no usable"):
        synth.gtsdb_backgrounds(tmp_path, [0], exclude_classes=[17])
    with pytest.raises(DatasetError, match="missing"):
        synth.gtsdb_backgrounds(tmp_path, [2])
    with pytest.raises(DatasetError, match="cannot read GTSDB"):
        synth.gtsdb_backgrounds(tmp_path / "nope", [0])


def test_bad_templates_are_refused(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="RGBA"):
        synth.Template("A", np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(DatasetError, match="transparent"):
        synth.Template("A", np.zeros((8, 8, 4), np.uint8))
    (tmp_path / "broken.png").write_bytes(b"not a png")
    with pytest.raises(DatasetError, match="cannot read sign template"):
        synth.template_from_png(tmp_path / "broken.png", "A")
    cv2.imwrite(str(tmp_path / "rgb.png"), np.full((8, 8, 3), 50, np.uint8))
    assert synth.template_from_png(tmp_path / "rgb.png", "A").rgba[..., 3].min() == 255


def test_synthesize_needs_backgrounds() -> None:
    with pytest.raises(DatasetError, match="no background"):
        next(synth.synthesize([disc(RED)], [], 1, seed=0))


def test_smaller_sets_are_the_start_of_larger_ones() -> None:
    templates = [dataclasses.replace(disc(RED), code="A"), dataclasses.replace(disc(BLUE), code="B")]
    small = list(synth.synthesize(templates, [green_background()], 2, seed=3, cfg=PLAIN))
    large = list(synth.synthesize(templates, [green_background()], 4, seed=3, cfg=PLAIN))
    assert [im.placements for im in small] == [im.placements for im in large[:2] + large[4:6]]


def test_distractors_can_be_listed_as_other(tmp_path: Path) -> None:
    cfg = dataclasses.replace(PLAIN, distractor_probability=1.0)
    images = list(
        synth.synthesize([disc(RED)], [green_background()], 3, seed=2, cfg=cfg, distractors=[plate(BLUE)])
    )
    csv_path = synth.write_box_dataset(images, tmp_path, unlabelled_as="other")
    with csv_path.open(newline="") as fh:
        classes = [row["class"] for row in csv.DictReader(fh)]
    n_others = sum(not p.labelled for im in images for p in im.placements)
    assert n_others >= 1
    assert sorted(classes) == sorted(["X"] * 3 + ["other"] * n_others)


def test_background_crop_keeps_the_boxes_inside_it() -> None:
    background = green_background(((10, 10, 20, 20), (250, 150, 260, 160)))
    part = background.crop(200, 100, 100, 100)
    assert part.rgb.shape == (100, 100, 3)
    assert part.keep_clear == ((50, 50, 60, 60),)
    with pytest.raises(DatasetError, match="outside"):
        background.crop(250, 0, 100, 100)
