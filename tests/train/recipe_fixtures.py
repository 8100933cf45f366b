"""Tiny generated data for the training-recipe tests: toy 'signs' (coloured discs) on noisy streets."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from detector_fixtures import random_feature_net

from geosigns.detect.features import save_feature_net

torch.set_num_threads(1)

RED = (220, 30, 30)
BLUE = (30, 60, 220)


def discs(n: int, colour: tuple[int, int, int], rng: np.random.Generator) -> np.ndarray:
    """n noisy 32×32 RGB patches with a disc of the colour (the sign fills 3/4 of the window)."""
    yy, xx = np.mgrid[:32, :32]
    disc = (yy - 15.5) ** 2 + (xx - 15.5) ** 2 < 12**2
    out = rng.integers(60, 120, (n, 32, 32, 3)).astype(np.uint8)
    out[:, disc] = np.clip(np.array(colour) + rng.integers(-20, 20, (n, 1, 3)), 0, 255).astype(np.uint8)
    return out


def street(rng: np.random.Generator, height: int = 120, width: int = 160) -> np.ndarray:
    return rng.integers(60, 120, (height, width, 3), dtype=np.uint8)


def with_sign(
    image: np.ndarray, colour: tuple[int, int, int], x: int, y: int, rng: np.random.Generator
) -> tuple:
    """Paste a 32-px disc window at (x, y); returns the sign's box (the disc's 24 px, pixel edges)."""
    image[y : y + 32, x : x + 32] = discs(1, colour, rng)[0]
    return (x + 4, y + 4, x + 28, y + 28)


def write_rgb(path: Path, image: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return path


def training_files(root: Path, classes: dict[str, tuple[int, int, int]]) -> dict[str, Path]:
    """Crop folders (15 per class), sign-free streets, a features file, and 4 scenes with their boxes
    (scene i holds every class once) written as box CSVs: ``boxes.csv`` (scenes 0-1) and
    ``validation.csv`` (scenes 2-3)."""
    rng = np.random.default_rng(0)
    for code, colour in classes.items():
        for i, patch in enumerate(discs(15, colour, rng)):
            write_rgb(root / "crops" / code.replace(":", "_") / f"{i}.png", patch)
    for i in range(2):
        write_rgb(root / "streets" / f"s{i}.jpg", street(rng))
    rows = {"boxes.csv": [], "validation.csv": []}
    for i in range(4):
        scene = street(rng)
        for k, (code, colour) in enumerate(classes.items()):
            box = with_sign(scene, colour, 10 + 60 * k, 20 + 40 * (i % 2), rng)
            rows["boxes.csv" if i < 2 else "validation.csv"].append((f"scene{i}.png", *box, code))
        write_rgb(root / f"scene{i}.png", scene)
    out = {}
    for name, lines in rows.items():
        text = "image,x1,y1,x2,y2,class\n" + "".join(",".join(map(str, r)) + "\n" for r in lines)
        (root / name).write_text(text)
        out[name] = root / name
    net, info = random_feature_net()
    save_feature_net(net, info, root / "features.safetensors")
    out.update(crops=root / "crops", streets=root / "streets", features=root / "features.safetensors")
    return out
