"""GTSRB loading: both layouts, crop geometry, and malformed datasets."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
from gtsrb_fixtures import ROI_XYXY, make_kaggle, make_official, sign_image

from geosigns.errors import DatasetError
from geosigns.train.gtsrb import crop_sign, load_crops, read_index


@pytest.mark.parametrize("ext", ["png", "jpg", "ppm"])
def test_kaggle_layout_reads_path_column(tmp_path: Path, ext: str) -> None:
    root = make_kaggle(tmp_path, ext=ext)
    train = load_crops(root, "train", out_px=32, sign_fraction=0.75)
    assert train.images.shape == (6, 32, 32, 3) and train.images.dtype == np.uint8
    assert train.class_ids.tolist() == [0, 0, 0, 3, 3, 3]
    assert train.skipped == ()
    test = load_crops(root, "test", out_px=32, sign_fraction=0.75, classes=[3])
    assert test.class_ids.tolist() == [3]
    assert test.paths[0].endswith(f"Test/00001.{ext}")


def test_official_layout_train_and_test(tmp_path: Path) -> None:
    root = make_official(tmp_path)
    index = read_index(root, "train")
    assert sorted(index["class_id"]) == [1, 1, 5, 5]
    assert all(Path(p).is_file() for p in index["path"])
    test = load_crops(root, "test", out_px=32, sign_fraction=0.75)
    assert test.class_ids.tolist() == [1, 5]


def test_crop_centres_the_roi_with_the_sign_fraction() -> None:
    crop = crop_sign(cv2.cvtColor(sign_image(2), cv2.COLOR_BGR2RGB), ROI_XYXY, out_px=32, sign_fraction=0.75)
    sign = (crop[..., 1] > 150).astype(np.uint8)  # the sign is green-ish, the background grey 90
    ys, xs = np.nonzero(sign)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (4, 27, 4, 27)  # 24 px centred in 32


def test_crop_outside_the_image_replicates_the_border() -> None:
    image = np.zeros((20, 20, 3), dtype=np.uint8)
    image[:, -1] = 255
    crop = crop_sign(image, (10, 5, 19, 14), out_px=16, sign_fraction=0.5)
    assert crop[:, -1].min() == 255 and crop[:, 0].max() == 0


def test_large_images_are_area_averaged() -> None:
    """Strong down-scaling of a fine checkerboard gives mid grey, not aliasing."""
    image = np.indices((256, 256)).sum(axis=0) % 2 * 255
    image = np.repeat(image[..., None], 3, axis=2).astype(np.uint8)
    crop = crop_sign(image, (32, 32, 223, 223), out_px=32, sign_fraction=0.75)
    assert abs(float(crop.mean()) - 127.5) < 5 and float(crop.std()) < 10


def test_missing_folder_or_csv_is_a_dataset_error(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="does not exist"):
        read_index(tmp_path / "absent", "train")
    with pytest.raises(DatasetError, match=r"neither Train\.csv"):
        read_index(tmp_path, "train")
    (tmp_path / "Final_Training" / "Images").mkdir(parents=True)
    with pytest.raises(DatasetError, match=r"GT-000NN\.csv"):
        read_index(tmp_path, "train")
    with pytest.raises(DatasetError, match=r"GT-final_test\.csv"):
        read_index(tmp_path, "test")


def test_missing_column_is_a_dataset_error(tmp_path: Path) -> None:
    root = make_kaggle(tmp_path)
    text = (root / "Train.csv").read_text().replace("ClassId", "Label")
    (root / "Train.csv").write_text(text)
    with pytest.raises(DatasetError, match=r"lacks column.*ClassId"):
        read_index(root, "train")


def test_non_numeric_roi_and_bad_class_are_dataset_errors(tmp_path: Path) -> None:
    root = make_kaggle(tmp_path)
    lines = (root / "Train.csv").read_text().splitlines()
    (root / "Train.csv").write_text("\n".join([*lines[:2], lines[2].replace(",4,", ",x,", 1), *lines[3:]]))
    with pytest.raises(DatasetError, match="row 3 has an ROI or ClassId that is no whole number"):
        read_index(root, "train")
    (root / "Train.csv").write_text("\n".join([*lines[:2], lines[2].replace(",0,Train", ",43,Train")]))
    with pytest.raises(DatasetError, match=r"outside 0\.\.42"):
        read_index(root, "train")


def test_unreadable_images_are_reported_and_skipped(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    root = make_kaggle(tmp_path)
    (root / "Train" / "0" / "00000_00001.png").write_bytes(b"not an image")
    (root / "Train" / "3" / "00003_00002.png").unlink()
    with caplog.at_level(logging.WARNING, logger="geosigns.train.gtsrb"):
        train = load_crops(root, "train", out_px=32, sign_fraction=0.75)
    assert len(train.images) == 4 and train.class_ids.tolist() == [0, 0, 3, 3]
    assert len(train.skipped) == 2 and all("not a readable image" in s for s in train.skipped)
    assert "skipping" in caplog.text


def test_no_readable_image_is_a_dataset_error(tmp_path: Path) -> None:
    root = make_kaggle(tmp_path, classes=(0,), per_class=1)
    (root / "Test" / "00000.png").unlink()
    with pytest.raises(DatasetError, match="none of the 1"):
        load_crops(root, "test", out_px=32, sign_fraction=0.75)
    with pytest.raises(DatasetError, match="no images of the requested classes"):
        load_crops(root, "train", out_px=32, sign_fraction=0.75, classes=[7])


@pytest.mark.parametrize(("column", "value"), [("Roi.X2", "inf"), ("ClassId", "1.5"), ("ClassId", "True")])
def test_an_index_value_that_is_no_whole_number_is_named(tmp_path: Path, column: str, value: str) -> None:
    """inf had been an internal error (IntCastingNaNError); a ClassId 1.5 had counted as class 1."""
    root = make_kaggle(tmp_path / "gtsrb")
    lines = (root / "Test.csv").read_text().splitlines()
    header = lines[0].split(",")
    row = lines[1].split(",")
    row[header.index(column)] = value
    (root / "Test.csv").write_text("\n".join([lines[0], ",".join(row), *lines[2:]]) + "\n")
    with pytest.raises(DatasetError, match=r"Test\.csv row 2 has an ROI or ClassId that is no whole number"):
        read_index(root, "test")
