"""Tiny fake GTSRB folders in both layouts, generated in code for the tests."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

ROI_XYXY = (4, 6, 19, 21)  # a 16×16 sign, inclusive pixel coordinates


def sign_image(class_id: int, size_px: int = 28) -> np.ndarray:
    """A grey image with a solid square 'sign' whose colour encodes the class (BGR for cv2.imwrite)."""
    image = np.full((size_px, size_px, 3), 90, dtype=np.uint8)
    x1, y1, x2, y2 = ROI_XYXY
    image[y1 : y2 + 1, x1 : x2 + 1] = ((97 * class_id) % 256, 200, 255 - (97 * class_id) % 256)
    return image


def make_kaggle(root: Path, classes: tuple[int, ...] = (0, 3), per_class: int = 3, ext: str = "png") -> Path:
    """Kaggle layout: Train.csv / Test.csv with a Path column; one test image per class."""
    rows = ["Width,Height,Roi.X1,Roi.Y1,Roi.X2,Roi.Y2,ClassId,Path"]
    test_rows = [rows[0]]
    for c in classes:
        (root / "Train" / str(c)).mkdir(parents=True, exist_ok=True)
        for i in range(per_class):
            rel = f"Train/{c}/{c:05d}_{i:05d}.{ext}"
            cv2.imwrite(str(root / rel), sign_image(c))
            rows.append(f"28,28,{','.join(map(str, ROI_XYXY))},{c},{rel}")
    (root / "Test").mkdir(parents=True, exist_ok=True)
    for j, c in enumerate(classes):
        rel = f"Test/{j:05d}.{ext}"
        cv2.imwrite(str(root / rel), sign_image(c))
        test_rows.append(f"28,28,{','.join(map(str, ROI_XYXY))},{c},{rel}")
    (root / "Train.csv").write_text("\n".join(rows) + "\n")
    (root / "Test.csv").write_text("\n".join(test_rows) + "\n")
    return root


def make_official(root: Path, classes: tuple[int, ...] = (1, 5), per_class: int = 2) -> Path:
    """Official layout: per-class GT-000NN.csv (';'-separated) and Final_Test/Images/GT-final_test.csv."""
    header = "Filename;Width;Height;Roi.X1;Roi.Y1;Roi.X2;Roi.Y2;ClassId"
    roi = ";".join(map(str, ROI_XYXY))
    for c in classes:
        folder = root / "Final_Training" / "Images" / f"{c:05d}"
        folder.mkdir(parents=True)
        lines = [header]
        for i in range(per_class):
            name = f"00000_{i:05d}.ppm"
            cv2.imwrite(str(folder / name), sign_image(c))
            lines.append(f"{name};28;28;{roi};{c}")
        (folder / f"GT-{c:05d}.csv").write_text("\n".join(lines) + "\n")
    test = root / "Final_Test" / "Images"
    test.mkdir(parents=True)
    lines = [header]
    for j, c in enumerate(classes):
        cv2.imwrite(str(test / f"{j:05d}.ppm"), sign_image(c))
        lines.append(f"{j:05d}.ppm;28;28;{roi};{c}")
    (test / "GT-final_test.csv").write_text("\n".join(lines) + "\n")
    return root
