"""Reading training examples: crop folders and box CSVs, with clear errors for malformed input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from geosigns.errors import DatasetError
from geosigns.train.examples import read_box_csv, read_crop_folder, sample_background

CODES = ["DE:237", "DE:240"]


def _write(path: Path, image: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return path


def test_crop_folder_reads_codes_with_underscore_for_colon(tmp_path: Path) -> None:
    red = np.zeros((40, 40, 3), np.uint8)
    red[..., 0] = 200
    _write(tmp_path / "DE_237" / "a.png", red)
    _write(tmp_path / "DE:240" / "b.png", red[:20, :20])
    _write(tmp_path / "background" / "c.png", red)
    (tmp_path / "DE_237" / "notes.txt").write_text("ignored")
    examples = read_crop_folder(tmp_path, [*CODES, "background"])
    assert sorted(examples.labels.tolist()) == ["DE:237", "DE:240", "background"]
    assert examples.patches.shape == (3, 32, 32, 3)
    assert examples.patches[..., 0].min() == 200  # RGB order kept


def test_crop_folder_errors(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="does not exist"):
        read_crop_folder(tmp_path / "nope", CODES)
    (tmp_path / "DE_999").mkdir()
    with pytest.raises(DatasetError, match="DE_999"):
        read_crop_folder(tmp_path, CODES)
    (tmp_path / "DE_999").rmdir()
    (tmp_path / "DE_237").mkdir()
    with pytest.raises(DatasetError, match=r"no \.jpg"):
        read_crop_folder(tmp_path, CODES)
    (tmp_path / "DE_237" / "broken.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(DatasetError, match="cannot read image"):
        read_crop_folder(tmp_path, CODES)


def test_box_csv_crops_the_sign_with_the_margin(tmp_path: Path) -> None:
    image = np.zeros((100, 120, 3), np.uint8)
    image[40:64, 50:74] = (0, 0, 255)  # a 24 px blue "sign"
    _write(tmp_path / "street.png", image)
    (tmp_path / "boxes.csv").write_text("image,x1,y1,x2,y2,class\nstreet.png,50,40,74,64,DE:237\n")
    examples = read_box_csv(tmp_path / "boxes.csv", CODES)
    patch = examples.patches[0]
    # the 24 px box fills the central 75 % (24 of 32 px) of the patch, surroundings around it
    assert (patch[5:27, 5:27, 2] > 200).all()
    assert (patch[:3, :, 2] < 50).all() and (patch[29:, :, 2] < 50).all()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("image,x1,y1,x2,class\n", "lacks column"),
        ("image,x1,y1,x2,y2,class\nstreet.png,a,0,10,10,DE:237\n", "must be numbers"),
        ("image,x1,y1,x2,y2,class\nstreet.png,10,0,5,10,DE:237\n", "x2 > x1"),
        ("image,x1,y1,x2,y2,class\nstreet.png,0,0,10,10,DE:999\n", "not in the catalogue"),
        ("image,x1,y1,x2,y2,class\nstreet.png,0,0,500,10,DE:237\n", "outside"),
        ("image,x1,y1,x2,y2,class\nmissing.png,0,0,10,10,DE:237\n", "cannot read image"),
        ("image,x1,y1,x2,y2,class\n", "no boxes"),
    ],
)
def test_box_csv_errors_name_the_problem(tmp_path: Path, content: str, message: str) -> None:
    _write(tmp_path / "street.png", np.zeros((50, 60, 3), np.uint8))
    (tmp_path / "boxes.csv").write_text(content)
    with pytest.raises(DatasetError, match=message):
        read_box_csv(tmp_path / "boxes.csv", CODES)


def test_background_windows_avoid_labelled_boxes(tmp_path: Path) -> None:
    image = np.zeros((200, 200, 3), np.uint8)
    image[:, 100:] = 255  # the right half is "a sign"
    path = _write(tmp_path / "bg.png", image)
    patches = sample_background(
        [path], 50, np.random.default_rng(0), {path: np.array([[100, 0, 200, 200]])}, max_side_px=60
    )
    assert len(patches) == 50 and set(patches.labels) == {"background"}
    assert patches.patches.max() < 128
