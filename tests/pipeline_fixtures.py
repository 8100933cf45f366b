"""Helpers for the pipeline tests: a tiny simulated tour, a tiny real detector, a spy on chunk detection.

The fixtures built from them live in tests/conftest.py (session scope: test_pipeline and test_cluster share
one tour, one model and one in-process run).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

import geosigns.cluster as cluster
from geosigns.pipeline import ProcessResult
from geosigns.simulate import SimulationConfig, simulate_tour

STAGES = ["ingest", "filter", "detect", "localize", "export"]
# keep about a third of this short ride's frames (the defaults are tuned for long real rides), and only
# candidates the tiny test model is fairly sure of (its random features make many weak ones)
TEST_TOML = (
    "\n[filter]\nbump_k = 1.2\nspeed_drop_threshold_mps2 = 0.1\n\n[detect]\nt_min = 0.5\n"
    "\n[localize]\nmin_single_view_score = 0.0\n"  # the tiny model's scores are low: map every sign
)


def make_sim_tour(root: Path) -> Path:
    simulate_tour(root, SimulationConfig(seed=2, n_frames=24, image_width_px=320, image_height_px=180))
    with (root / "tour.toml").open("a") as fh:
        fh.write(TEST_TOML)
    return root


def make_model(sim_tour: Path, folder: Path) -> Path:
    """A tiny real detector: random CNN features, a 10-tree forest fitted on the tour's true boxes."""
    from geosigns.catalogue import load_catalogue
    from geosigns.detect.features import FeatureNet, FeatureNetInfo
    from geosigns.detect.forest import ForestConfig
    from geosigns.detect.model import ScaleConfig, save_model
    from geosigns.train.detector import TrainConfig, train_detector
    from geosigns.train.examples import read_box_csv, sample_background

    torch.set_num_threads(1)
    torch.manual_seed(0)
    truth = pd.read_csv(sim_tour / "truth_detections.csv")
    truth.rename(columns={"file": "image"})[["image", "x1", "y1", "x2", "y2", "class"]].to_csv(
        folder / "boxes.csv", index=False
    )
    catalogue = load_catalogue()
    images = sim_tour / "images"
    signs = read_box_csv(folder / "boxes.csv", catalogue.codes, images)
    avoid = {images / f: b[["x1", "y1", "x2", "y2"]].to_numpy() for f, b in truth.groupby("file")}
    rng = np.random.default_rng(0)
    background = sample_background(sorted(images.glob("*.jpg")), 300, rng, avoid, 12.0, 60.0)
    config = TrainConfig(
        forest=ForestConfig(n_trees=10, class_weight="balanced_subsample"),
        scales=ScaleConfig(first_scale=1.5, n_scales=1),  # signs here are 12-21 px wide
        default_threshold=0.5,
    )
    info = FeatureNetInfo(class_ids=(0, 1, 2), metadata={"command": "random test net"})
    model = train_detector(signs, background, catalogue, FeatureNet(n_classes=3).eval(), info, config)
    return save_model(model, folder / "model")


@dataclass(frozen=True)
class Run:
    tour: Path
    out: Path
    result: ProcessResult
    calls: list[list[str]]


def recording(calls: list[list[str]]) -> Callable[..., cluster.ChunkResult]:
    """The real detection of a chunk of decoded frames, noting the frames of every call."""
    real = cluster.detect_decoded

    def record(model: object, frames: list[cluster.Decoded], cfg: object) -> cluster.ChunkResult:
        calls.append([name for name, _ in frames])
        return real(model, frames, cfg)  # type: ignore[arg-type]

    return record
