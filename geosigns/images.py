"""Reading images: the one decoder that detection, training and the simulator share."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from geosigns.errors import DatasetError


def read_image(path: Path) -> np.ndarray:
    """An image file as uint8 RGB (H, W, 3); DatasetError when it cannot be decoded."""
    return decode_image(path.read_bytes() if path.is_file() else None, str(path))


def decode_image(data: bytes | None, name: str) -> np.ndarray:
    """Image file bytes (JPEG/PNG/PPM) as uint8 RGB; DatasetError naming ``name`` when they are not one."""
    buffer = np.frombuffer(data, dtype=np.uint8) if data else None
    try:
        image = cv2.imdecode(buffer, cv2.IMREAD_COLOR) if buffer is not None else None
    except cv2.error as exc:  # a header declaring more pixels than OpenCV decodes (2^30)
        reason = str(exc).strip().splitlines()[-1]
        raise DatasetError(f"cannot read image {name}: OpenCV refuses it ({reason})") from exc
    if image is None:
        raise DatasetError(f"cannot read image {name}: missing or not a JPEG/PNG/PPM file")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
