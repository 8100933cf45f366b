"""Read GTSRB (Stallkamp et al. 2012) into memory as square uint8 crops around each sign's ROI.

Two layouts are understood, detected from the files present under the root folder:

* Kaggle: ``Train.csv`` / ``Test.csv`` (comma-separated, ``Path`` relative to the root; png / jpg / ppm);
* official: ``Final_Training/Images/000NN/GT-000NN.csv`` (';'-separated, ``Filename`` relative to the
  CSV's folder) and, for the test split, ``GT-final_test.csv`` (the annotated test index distributed
  separately; looked for in ``Final_Test/Images``, ``Final_Test`` and the root).

Crops are centred on the ROI with the sign's side spanning ``sign_fraction`` of the crop, replicating
border pixels where the crop leaves the image, so training crops look like the detector's windows.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import pandas as pd

from geosigns.errors import DatasetError

log = logging.getLogger(__name__)

Split = Literal["train", "test"]
N_CLASSES = 43
ROI_COLUMNS = ("Roi.X1", "Roi.Y1", "Roi.X2", "Roi.Y2")
_KAGGLE_CSV = {"train": "Train.csv", "test": "Test.csv"}
_OFFICIAL_TEST_CSV = (
    "Final_Test/Images/GT-final_test.csv",
    "Final_Test/GT-final_test.csv",
    "GT-final_test.csv",
)
INDEX_COLUMNS = ("path", "x1", "y1", "x2", "y2", "class_id")
CLASS_NAMES = (
    *(f"speed limit {v}" for v in (20, 30, 50, 60, 70, 80)),
    "end of speed limit 80",
    "speed limit 100",
    "speed limit 120",
    "no overtaking",
    "no overtaking (trucks)",
    "priority at next intersection",
    "priority road",
    "give way",
    "stop",
    "no vehicles",
    "no trucks",
    "no entry",
    "danger",
    "bend left",
    "bend right",
    "double bend",
    "uneven road",
    "slippery road",
    "road narrows",
    "road works",
    "traffic signals",
    "pedestrians",
    "children crossing",
    "cycles crossing",
    "snow",
    "wild animals",
    "end of all restrictions",
    "turn right",
    "turn left",
    "ahead only",
    "straight or right",
    "straight or left",
    "keep right",
    "keep left",
    "roundabout",
    "end of no overtaking",
    "end of no overtaking (trucks)",
)
"""GTSRB class id -> short English name (after the GTSDB ReadMe's class list)."""


@dataclass(frozen=True)
class GtsrbCrops:
    """Crops of one split: images[i] shows a sign of GTSRB class class_ids[i], read from paths[i]."""

    images: np.ndarray
    """(N, out_px, out_px, 3) uint8 RGB."""
    class_ids: np.ndarray
    """(N,) int64 GTSRB class ids."""
    paths: tuple[str, ...]
    skipped: tuple[str, ...]
    """One line per image that could not be used (unreadable file, empty ROI), for the user to review."""


def read_index(root: Path, split: Split) -> pd.DataFrame:
    """The split's annotations with INDEX_COLUMNS (absolute ``path``; inclusive pixel ROI; ``class_id``)."""
    if not root.is_dir():
        raise DatasetError(f"GTSRB folder {root} does not exist; pass the folder that holds Train.csv")
    kaggle = root / _KAGGLE_CSV[split]
    if kaggle.is_file():
        return _normalise(_read_csv(kaggle, sep=","), kaggle, base=root, path_column="Path")
    if (root / "Final_Training").is_dir() or any((root / name).is_file() for name in _OFFICIAL_TEST_CSV):
        return _read_official(root, split)
    if split == "test" and (root / _KAGGLE_CSV["train"]).is_file():
        raise DatasetError(
            f"{root} holds {_KAGGLE_CSV['train']} but no {kaggle.name} (the test images' index, with "
            "ClassId), which evaluates the network; add it from the GTSRB download"
        )
    raise DatasetError(
        f"{root} holds neither {_KAGGLE_CSV[split]} (Kaggle layout) nor Final_Training/ (official layout); "
        "pass the GTSRB root folder"
    )


def _read_official(root: Path, split: Split) -> pd.DataFrame:
    if split == "test":
        for name in _OFFICIAL_TEST_CSV:
            csv = root / name
            if csv.is_file():
                images = root / "Final_Test" / "Images"
                base = images if images.is_dir() else csv.parent
                return _normalise(_read_csv(csv, sep=";"), csv, base=base, path_column="Filename")
        raise DatasetError(
            f"no GT-final_test.csv under {root}; download the annotated test index (GTSRB_Final_Test_GT.zip) "
            "into Final_Test/Images"
        )
    csvs = sorted((root / "Final_Training" / "Images").glob("*/GT-*.csv"))
    if not csvs:
        raise DatasetError(
            f"no Final_Training/Images/000NN/GT-000NN.csv under {root}; is the download complete?"
        )
    parts = [
        _normalise(_read_csv(csv, sep=";"), csv, base=csv.parent, path_column="Filename") for csv in csvs
    ]
    return pd.concat(parts, ignore_index=True)


def _read_csv(csv: Path, sep: str) -> pd.DataFrame:
    try:
        return pd.read_csv(csv, sep=sep)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as exc:
        raise DatasetError(f"cannot read {csv} ({exc}); is it a GTSRB annotation file?") from exc


def _normalise(table: pd.DataFrame, csv: Path, base: Path, path_column: str) -> pd.DataFrame:
    table.columns = [str(c).strip() for c in table.columns]
    missing = [c for c in (path_column, *ROI_COLUMNS, "ClassId") if c not in table.columns]
    if missing:
        raise DatasetError(f"{csv} lacks column(s) {', '.join(missing)}; is it a GTSRB annotation file?")
    numeric = table[[*ROI_COLUMNS, "ClassId"]].apply(pd.to_numeric, errors="coerce").astype(float)
    whole = np.isfinite(numeric) & (numeric == np.round(numeric))  # pixels and ids: whole numbers (1.5, inf)
    if not whole.all().all():
        bad = int((~whole).any(axis=1).to_numpy().argmax())
        raise DatasetError(
            f"{csv} row {bad + 2} has an ROI or ClassId that is no whole number; fix or remove that row"
        )
    class_id = numeric["ClassId"].astype("int64")
    if not class_id.between(0, N_CLASSES - 1).all():
        raise DatasetError(f"{csv} has ClassId values outside 0..{N_CLASSES - 1}")
    return pd.DataFrame(
        {
            "path": [str(base / str(p)) for p in table[path_column]],
            "x1": numeric["Roi.X1"].astype("int64"),
            "y1": numeric["Roi.Y1"].astype("int64"),
            "x2": numeric["Roi.X2"].astype("int64"),
            "y2": numeric["Roi.Y2"].astype("int64"),
            "class_id": class_id,
        }
    )


def crop_sign(
    image_rgb: np.ndarray, roi_xyxy: Sequence[float], out_px: int, sign_fraction: float
) -> np.ndarray:
    """Square crop (out_px, out_px, 3) centred on the inclusive-pixel ROI, whose longer side spans
    sign_fraction of the crop; pixels outside the image replicate the border."""
    x1, y1, x2, y2 = (float(v) for v in roi_xyxy)
    side_src = max(x2 - x1 + 1.0, y2 - y1 + 1.0) / sign_fraction
    centre_x, centre_y = (x1 + x2 + 1.0) / 2.0, (y1 + y2 + 1.0) / 2.0  # pixel-edge coordinates
    shrink = side_src / out_px
    if shrink > 1.5:  # area-average first: bilinear sampling alone would alias strong down-scaling
        height, width = image_rgb.shape[:2]
        new_w, new_h = max(1, round(width / shrink)), max(1, round(height / shrink))
        image_rgb = cv2.resize(image_rgb, (new_w, new_h), interpolation=cv2.INTER_AREA)
        fx, fy = new_w / width, new_h / height
        centre_x, centre_y, side_src = centre_x * fx, centre_y * fy, side_src * (fx + fy) / 2.0
    scale = out_px / side_src
    # output pixel centre u + 0.5 maps to source edge coordinate centre + (u + 0.5 - out/2) / scale
    matrix = np.array(
        [
            [scale, 0.0, out_px / 2.0 - scale * centre_x - 0.5 + 0.5 * scale],
            [0.0, scale, out_px / 2.0 - scale * centre_y - 0.5 + 0.5 * scale],
        ]
    )
    return cv2.warpAffine(
        image_rgb, matrix, (out_px, out_px), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


def _read_rgb(path: str) -> np.ndarray | None:
    """The image, or None when missing or unreadable (the caller names it; OpenCV would only print)."""
    if not Path(path).is_file():
        return None
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    return None if image is None else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def load_crops(
    root: Path,
    split: Split,
    out_px: int,
    sign_fraction: float,
    classes: Sequence[int] | None = None,
    n_threads: int = 2,
) -> GtsrbCrops:
    """Read and crop every image of the split (of the given classes only, if any) into memory."""
    index = read_index(root, split)
    if classes is not None:
        index = index[index["class_id"].isin(list(classes))].reset_index(drop=True)
    if index.empty:
        raise DatasetError(f"the GTSRB {split} split under {root} has no images of the requested classes")

    def crop(row: tuple[str, int, int, int, int, int]) -> np.ndarray | str:
        path, x1, y1, x2, y2, _ = row
        if x2 < x1 or y2 < y1:
            return f"{path}: empty ROI ({x1}, {y1}, {x2}, {y2})"
        image = _read_rgb(path)
        if image is None:
            return f"{path}: missing or not a readable image"
        return crop_sign(image, (x1, y1, x2, y2), out_px, sign_fraction)

    rows = list(index[list(INDEX_COLUMNS)].itertuples(index=False, name=None))
    with ThreadPoolExecutor(max_workers=n_threads) as pool:
        results = list(pool.map(crop, rows, chunksize=256))
    ok = np.array([not isinstance(r, str) for r in results])
    skipped = tuple(r for r in results if isinstance(r, str))
    for message in skipped[:5]:
        log.warning("skipping %s", message)
    if len(skipped) > 5:
        log.warning("skipping %d more GTSRB images", len(skipped) - 5)
    if not ok.any():
        raise DatasetError(f"none of the {len(rows)} GTSRB {split} images under {root} could be read")
    images = np.stack([r for r in results if not isinstance(r, str)])
    log.info("read %d GTSRB %s crops from %s (%d skipped)", len(images), split, root, len(skipped))
    return GtsrbCrops(
        images=images,
        class_ids=index["class_id"].to_numpy(dtype=np.int64)[ok],
        paths=tuple(index["path"][ok]),
        skipped=skipped,
    )
