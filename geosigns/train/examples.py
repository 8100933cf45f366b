"""Labelled training examples for the forest: crop folders, full images with a box CSV, background patches.

All examples become 32×32 RGB patches in the feature network's crop convention: the sign's box is the
central ``SIGN_FRACTION`` of the patch (see :mod:`geosigns.detect.features`), exactly what a detection
window at the right scale shows. A crop-folder image is taken to follow that convention already; boxes from
a CSV are widened by the margin and cut from the full image with its real surroundings.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from geosigns.catalogue import spelled_code
from geosigns.detect.crops import crop_window, interpolation
from geosigns.detect.features import PATCH_PX, SIGN_FRACTION
from geosigns.errors import DatasetError
from geosigns.evaluate.labelled import read_box_rows
from geosigns.images import read_image
from geosigns.train.gtsrb import crop_sign

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".ppm")


@dataclass(frozen=True)
class ExampleSet:
    """Patches (N, 32, 32, 3) uint8 RGB, labels (class code, ``background`` or ``other``), sources."""

    patches: np.ndarray
    labels: np.ndarray
    sources: np.ndarray

    def __post_init__(self) -> None:
        if not (len(self.patches) == len(self.labels) == len(self.sources)):
            raise ValueError("patches, labels and sources differ in length")

    def __len__(self) -> int:
        return len(self.labels)

    @classmethod
    def empty(cls) -> ExampleSet:
        return cls(np.zeros((0, PATCH_PX, PATCH_PX, 3), np.uint8), np.zeros(0, object), np.zeros(0, object))

    @classmethod
    def concat(cls, sets: Iterable[ExampleSet]) -> ExampleSet:
        sets = [s for s in sets if len(s)]
        if not sets:
            return cls.empty()
        return cls(
            np.concatenate([s.patches for s in sets]),
            np.concatenate([s.labels for s in sets]).astype(object),
            np.concatenate([s.sources for s in sets]).astype(object),
        )

    def take(self, mask: np.ndarray) -> ExampleSet:
        return ExampleSet(self.patches[mask], self.labels[mask], self.sources[mask])

    def counts(self) -> dict[str, int]:
        codes, n = np.unique(self.labels.astype(str), return_counts=True)
        return dict(zip(codes.tolist(), n.tolist(), strict=True))


def read_crop_folder(root: Path, codes: Sequence[str]) -> ExampleSet:
    """Crops in ``root/<class code>/*.jpg|png`` (``DE_240`` may stand for ``DE:240``; also ``background``,
    ``other``). Each crop must follow the crop convention (sign = central 75 %); it is resized to 32×32."""
    if not root.is_dir():
        raise DatasetError(f"example folder {root} does not exist; expected {root}/<class code>/*.jpg")
    known = set(codes)
    patches, labels, sources = [], [], []
    unknown = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        code = spelled_code(folder.name, known)
        if code is None:
            unknown.append(folder.name)
            continue
        for file in sorted(folder.iterdir()):
            if file.suffix.lower() not in IMAGE_SUFFIXES:
                continue
            image = read_image(file)
            patches.append(cv2.resize(image, (PATCH_PX, PATCH_PX), interpolation=interpolation(image)))
            labels.append(code)
            sources.append(str(file))
    if unknown:
        raise DatasetError(
            f"{root}: folder(s) {', '.join(unknown)} name no class of the catalogue; "
            f"use one of {', '.join(codes)}"
        )
    if not patches:
        raise DatasetError(f"{root} holds no .jpg/.png crops in <class code>/ sub-folders")
    return ExampleSet(np.stack(patches), np.array(labels, object), np.array(sources, object))


def _parse_box(csv_path: Path, line: int, row: dict[str, str]) -> list[float]:
    try:
        box = [float(row[c]) for c in ("x1", "y1", "x2", "y2")]
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{csv_path} line {line}: box coordinates must be numbers") from exc
    if not (box[2] > box[0] and box[3] > box[1]):
        raise DatasetError(f"{csv_path} line {line}: need x2 > x1 and y2 > y1, got {box}")
    return box


def _image_only(row: dict[str, str]) -> bool:
    """A row naming an image and nothing else: a frame without signs (as validation reads it)."""
    return not any(str(row[c] or "").strip() for c in ("x1", "y1", "x2", "y2", "class"))


def boxes_by_image(csv_path: Path, image_root: Path | None = None) -> dict[Path, np.ndarray]:
    """All boxes (N, 4) of a box CSV per image path, e.g. to keep background windows off them; an
    image-only row lists a frame without signs."""
    image_root = csv_path.parent if image_root is None else image_root
    out: dict[Path, list[list[float]]] = {}
    for line, row in enumerate(read_box_rows(csv_path), start=2):
        boxes = out.setdefault(image_root / str(row["image"]).strip(), [])
        if not _image_only(row):
            boxes.append(_parse_box(csv_path, line, row))
    return {path: np.array(boxes).reshape(-1, 4) for path, boxes in out.items()}


def read_box_csv(csv_path: Path, codes: Sequence[str], image_root: Path | None = None) -> ExampleSet:
    """Examples from full images and a CSV ``image,x1,y1,x2,y2,class`` (pixel edges; image paths relative
    to ``image_root``, default the CSV's folder)."""
    image_root = csv_path.parent if image_root is None else image_root
    known = set(codes)
    rows = read_box_rows(csv_path)
    patches, labels, sources = [], [], []
    images: dict[str, np.ndarray] = {}
    for line, row in enumerate(rows, start=2):
        if _image_only(row):
            continue  # a frame without signs: no example, but a mining and gate frame
        code = spelled_code(str(row["class"] or ""), known)
        if code is None:
            raise DatasetError(
                f"{csv_path} line {line}: class {row['class']!r} is not in the catalogue "
                f"(known: {', '.join(codes)})"
            )
        box = _parse_box(csv_path, line, row)
        name = str(row["image"]).strip()
        if name not in images:
            images[name] = read_image(image_root / name)
        height, width = images[name].shape[:2]
        if box[0] < 0 or box[1] < 0 or box[2] > width or box[3] > height:
            raise DatasetError(f"{csv_path} line {line}: box {box} lies outside {name} ({width}×{height} px)")
        # crop_sign takes inclusive pixel ROIs; CSV boxes are pixel edges
        roi = (box[0], box[1], box[2] - 1, box[3] - 1)
        patches.append(crop_sign(images[name], roi, PATCH_PX, SIGN_FRACTION))
        labels.append(code)
        sources.append(f"{name}:{line}")
    if not patches:
        raise DatasetError(f"{csv_path} lists no boxes")
    return ExampleSet(np.stack(patches), np.array(labels, object), np.array(sources, object))


def sample_background(
    images: Sequence[Path],
    n: int,
    rng: np.random.Generator,
    avoid: Mapping[Path, np.ndarray] | None = None,
    min_side_px: float = 24.0,
    max_side_px: float = 200.0,
) -> ExampleSet:
    """n random square windows (side log-uniform) from the images, none touching a box in ``avoid``."""
    if not images:
        raise DatasetError("no background images given; pass a folder of street images without signs")
    avoid = avoid or {}
    patches: list[np.ndarray] = []
    sources: list[str] = []
    per_image = int(np.ceil(n / len(images)))
    for path in images:
        image = read_image(path)
        height, width = image.shape[:2]
        boxes = avoid.get(path, np.zeros((0, 4)))
        taken = tries = 0
        while taken < per_image and tries < per_image * 20 and len(patches) < n:
            tries += 1
            side = float(np.exp(rng.uniform(np.log(min_side_px), np.log(min(max_side_px, height, width)))))
            x1, y1 = rng.uniform(0, width - side), rng.uniform(0, height - side)
            window = (x1, y1, x1 + side, y1 + side)
            if len(boxes) and _overlaps(window, boxes):
                continue
            patches.append(crop_window(image, window))
            sources.append(f"{path.name}:{x1:.0f},{y1:.0f},{side:.0f}")
            taken += 1
    if not patches:
        return ExampleSet.empty()
    return ExampleSet(
        np.stack(patches), np.array(["background"] * len(patches), object), np.array(sources, object)
    )


def _overlaps(window: tuple[float, float, float, float], boxes: np.ndarray) -> bool:
    x1, y1, x2, y2 = window
    return bool(np.any((boxes[:, 0] < x2) & (boxes[:, 2] > x1) & (boxes[:, 1] < y2) & (boxes[:, 3] > y1)))


def augment(patches: np.ndarray, copies: int, rng: np.random.Generator) -> np.ndarray:
    """``copies`` jittered versions of each patch: perspective/scale/shift, rotation, brightness, contrast,
    blur, noise and JPEG artefacts (new views of the same labelled examples, not new examples)."""
    out = []
    size = patches.shape[1]
    corners = np.array([[0, 0], [size, 0], [size, size], [0, size]], dtype=np.float32)
    for patch in patches:
        for _ in range(copies):
            scale = rng.uniform(0.85, 1.15)
            angle = np.deg2rad(rng.uniform(-8, 8))
            centre = size / 2 + rng.uniform(-1.5, 1.5, 2)
            rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]) * scale
            moved = (corners - size / 2) @ rot.T + centre + rng.normal(0, 0.8, (4, 2))
            warp = cv2.getPerspectiveTransform(corners, moved.astype(np.float32))
            img = cv2.warpPerspective(patch, warp, (size, size), borderMode=cv2.BORDER_REFLECT)
            img = img.astype(np.float32) * rng.uniform(0.6, 1.4) + rng.uniform(-25, 25)
            img = (img - img.mean()) * rng.uniform(0.7, 1.3) + img.mean()
            if rng.random() < 0.4:
                img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.4, 1.2))
            img = img + rng.normal(0, rng.uniform(0, 6), img.shape)
            img8 = np.clip(img, 0, 255).astype(np.uint8)
            if rng.random() < 0.5:
                _, buf = cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 90))])
                img8 = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
            out.append(img8)
    return np.stack(out) if out else np.zeros((0, *patches.shape[1:]), np.uint8)
