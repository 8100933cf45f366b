"""Session fixtures shared by test_pipeline.py and test_cluster.py (helpers: pipeline_fixtures.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from pipeline_fixtures import Run, make_model, make_sim_tour, recording

import geosigns.cluster as cluster
from geosigns.pipeline import process


@pytest.fixture(scope="session")
def sim_tour(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_sim_tour(tmp_path_factory.mktemp("sim") / "ride")


@pytest.fixture(scope="session")
def model_path(sim_tour: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_model(sim_tour, tmp_path_factory.mktemp("model"))


@pytest.fixture(scope="session")
def first_run(sim_tour: Path, model_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Run:
    """The whole pipeline, run once in this process; other tests start from or compare with copies of it."""
    calls: list[list[str]] = []
    out = tmp_path_factory.mktemp("first") / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cluster, "detect_decoded", recording(calls))
        result = process([sim_tour], out, model_path=model_path, device="cpu")
    return Run(sim_tour, out, result, calls)
