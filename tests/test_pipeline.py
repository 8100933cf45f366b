"""The pipeline on a tiny simulated tour: stages, reports, reuse, refusal, resume, several tours, CLI."""

from __future__ import annotations

import json
import logging
import shutil
import threading
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from typing import Any

import geopandas as gpd
import numpy as np
import pandas as pd
import pyogrio
import pytest
import torch
from click.testing import CliRunner
from pipeline_fixtures import STAGES, Run, recording

import geosigns.cluster as cluster
import geosigns.ingest as ingest_stage
from geosigns.cli import cli
from geosigns.config import LocalizeConfig
from geosigns.errors import OutputExistsError
from geosigns.pipeline import TOUR_OUTPUTS, ProcessResult, process


@pytest.fixture
def tour(sim_tour: Path, tmp_path: Path) -> Path:
    """A private copy (same mtimes, so the same fingerprints), so tests may edit it."""
    return Path(shutil.copytree(sim_tour, tmp_path / "ride"))


@pytest.fixture
def done(first_run: Run, tmp_path: Path) -> Path:
    """A private copy of the first run's output folder, for the tour fixture's copy."""
    return Path(shutil.copytree(first_run.out, tmp_path / "out"))


@pytest.fixture
def detect_calls(monkeypatch: pytest.MonkeyPatch) -> list[list[str]]:
    calls: list[list[str]] = []
    monkeypatch.setattr(cluster, "detect_decoded", recording(calls))
    return calls


def _mtimes(out: Path) -> dict[str, int]:
    return {p.relative_to(out).as_posix(): p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}


def test_one_tour_runs_every_stage_and_writes_every_output(first_run: Run) -> None:
    out, reports = first_run.out, first_run.result.tours["ride"]
    assert list(reports) == STAGES and not any(r["reused"] for r in reports.values())
    for stage in STAGES:
        on_disk = json.loads((out / "reports" / f"{stage}.json").read_text())
        assert on_disk["finished"] is True and on_disk["wall_s"] >= 0

    filtered = pd.read_csv(out / "filter.csv")
    assert reports["ingest"]["frames"] == 24 == len(filtered)
    kept = set(filtered.loc[filtered["keep"], "file"])
    assert reports["filter"]["kept"] == len(kept) > 0
    assert {f for call in first_run.calls for f in call} == kept  # only kept frames are detected
    detections = pd.read_csv(out / "detections.csv")
    assert reports["detect"]["detections"] == len(detections) > 0
    assert set(detections["file"]) <= kept and sum(reports["detect"]["per_class"].values()) == len(detections)
    observations = gpd.read_file(out / "observations.geojson")
    signs = gpd.read_file(out / "signs.geojson")
    assert len(observations) == reports["localize"]["observations"] <= len(detections)
    assert len(signs) == reports["localize"]["signs"] <= len(observations)
    layers = dict(pyogrio.list_layers(out / "signs.gpkg").tolist())
    assert layers == {"signs": "Point", "observations": "Point", "track": "LineString", "frames": "Point"}
    assert len(gpd.read_file(out / "signs.gpkg", layer="frames")) == 24
    nodes = ET.parse(out / "signs.osm").getroot().findall("node")
    assert len(nodes) == len(signs)
    assert (out / "tour.rrd").read_bytes()[:3] == b"RRF"
    assert not (out / "cache").exists()  # the detection cache is gone once detections.csv exists


def test_a_rerun_reuses_everything_and_touches_nothing(
    tour: Path, done: Path, model_path: Path, detect_calls: list[list[str]]
) -> None:
    before = _mtimes(done)
    result = process([tour], done, model_path=model_path)
    assert all(r["reused"] for r in result.tours["ride"].values())
    assert _mtimes(done) == before and detect_calls == []


def test_changed_inputs_are_refused_without_force_and_redone_with_it(
    tour: Path, done: Path, model_path: Path, detect_calls: list[list[str]]
) -> None:
    toml = (tour / "tour.toml").read_text()
    (tour / "tour.toml").write_text(toml.replace("bump_k = 1.2", "bump_k = 2.0"))
    before = _mtimes(done)
    with pytest.raises(OutputExistsError, match=r"filter\.csv was made from other inputs.*--force"):
        process([tour], done, model_path=model_path)
    assert _mtimes(done) == before
    result = process([tour], done, model_path=model_path, force=True)
    assert not any(r["reused"] for r in result.tours["ride"].values())
    after = _mtimes(done)
    assert all(after[name] != before[name] for name in ("frames.csv", "filter.csv", "tour.rrd"))


def test_interrupted_detection_resumes_from_the_per_frame_cache(
    tour: Path,
    tmp_path: Path,
    model_path: Path,
    detect_calls: list[list[str]],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    out = tmp_path / "out"
    detect = cluster.detect_decoded

    def interrupted(model: object, frames: list[cluster.Decoded], cfg: object) -> cluster.ChunkResult:
        if len(detect_calls) == 1:  # the first chunk went through; Ctrl+C during the second
            raise KeyboardInterrupt
        return detect(model, frames, cfg)  # type: ignore[arg-type]

    monkeypatch.setattr(cluster, "detect_decoded", interrupted)
    with pytest.raises(KeyboardInterrupt):
        process([tour], out, model_path=model_path)
    first_chunk = detect_calls[0]
    assert not (out / "detections.csv").exists()
    assert json.loads((out / "reports" / "detect.json").read_text())["finished"] is False

    monkeypatch.setattr(cluster, "detect_decoded", detect)
    (cache,) = (out / "cache").glob("detections-*.jsonl")
    cached = cache.read_bytes()
    other = {"detect": {"t_min": 0.3}}  # other inputs: the interrupted run's frames are not dropped
    with pytest.raises(OutputExistsError, match=r"detections-.*\.jsonl holds frames an interrupted run"):
        process([tour], out, model_path=model_path, overrides=other)
    assert cache.read_bytes() == cached
    assert json.loads((out / "reports" / "detect.json").read_text())["finished"] is False
    result = process([tour], out, model_path=model_path)  # same inputs: no --force needed
    detect_report = result.tours["ride"]["detect"]
    assert detect_report["frames_from_cache"] == len(first_chunk)
    redone = {f for call in detect_calls[1:] for f in call}
    assert redone.isdisjoint(first_chunk) and len(redone) == detect_report["frames"] - len(first_chunk)


def test_several_tours_get_own_folders_and_fused_signs(
    tour: Path, first_run: Run, tmp_path: Path, model_path: Path, detect_calls: list[list[str]]
) -> None:
    second = Path(shutil.copytree(tour, tmp_path / "again" / "ride"))  # same name: gets a suffix
    out = tmp_path / "all"
    for name in ("ride", "ride-2"):  # both tours already processed: only the fusion runs
        shutil.copytree(first_run.out, out / name)
    result = process([tour, second], out, model_path=model_path)
    assert sorted(result.tours) == ["ride", "ride-2"] and detect_calls == []
    assert all(r["reused"] for stages in result.tours.values() for r in stages.values())
    assert result.fused is not None and result.fused["tours"] == 2
    per_tour = gpd.read_file(out / "ride" / "signs.geojson")
    fused = gpd.read_file(out / "signs.geojson")
    assert result.fused["observations"] == 2 * first_run.result.tours["ride"]["localize"]["observations"]
    # the same ride twice: at most as many signs as one ride, together seen twice as often
    assert len(fused) <= len(per_tour)
    assert fused["n_observations"].sum() == 2 * per_tour["n_observations"].sum()
    assert {"signs.gpkg", "signs.osm", "observations.geojson"} <= {p.name for p in out.iterdir()}
    assert not (out / "tour.rrd").exists()  # recordings are per tour


def test_several_tours_written_inside_one_of_them_resume(
    tour: Path, first_run: Run, tmp_path: Path, model_path: Path, detect_calls: list[list[str]]
) -> None:
    """`process a b -o a/out`: a's fingerprint had hashed b's outputs and the fusion in a/out, so every
    rerun refused ("made from other inputs")."""
    other = Path(shutil.copytree(tour, tmp_path / "other"))
    out = tour / "geosigns-out"
    for name in ("ride", "other"):
        shutil.copytree(first_run.out, out / name)
    first = process([tour, other], out, model_path=model_path)
    again = process([tour, other], out, model_path=model_path)
    assert first.failed == again.failed == {} and sorted(again.tours) == ["other", "ride"]
    assert all(r["reused"] for stages in again.tours.values() for r in stages.values())
    assert again.fused is not None and again.fused["reused"] and detect_calls == []


def test_several_tours_fuse_with_their_own_localize_settings(
    tour: Path,
    first_run: Run,
    tmp_path: Path,
    model_path: Path,
    caplog: pytest.LogCaptureFixture,
    detect_calls: list[list[str]],
) -> None:
    def fused(scales: tuple[float, float]) -> gpd.GeoDataFrame:
        out = tmp_path / f"out-{scales[0]}-{scales[1]}"
        tours = []
        for name, scale in zip(("a", "b"), scales, strict=True):
            copy = Path(shutil.copytree(tour, tmp_path / f"tours-{out.name}" / name))
            with (copy / "tour.toml").open("a") as fh:
                fh.write(f"accuracy_scale = {scale}\n")  # under TEST_TOML's [localize]
            shutil.copytree(first_run.out, out / name)  # ingest, filter, detect reused
            for done in (*TOUR_OUTPUTS, "reports/localize.json", "reports/export.json"):
                (out / name / done).unlink()
            tours.append(copy)
        process(tours, out, model_path=model_path)
        return gpd.read_file(out / "signs.geojson")

    alike = fused((2.0, 2.0))
    with caplog.at_level(logging.WARNING, logger="geosigns.pipeline"):
        mixed = fused((2.0, 1.0))
    assert "differ in accuracy_scale" in caplog.text
    # both tours ask for radii twice as wide: the joint fusion follows them; when they disagree it falls
    # back to the run's settings (the default scale)
    assert len(alike) == len(mixed) > 0 and detect_calls == []
    default = LocalizeConfig().accuracy_scale
    np.testing.assert_allclose(alike["accuracy_m"], 2.0 / default * mixed["accuracy_m"], rtol=0.01)


def test_a_tour_without_observations_joins_the_joint_fusion() -> None:
    from types import SimpleNamespace

    from geosigns.config import Config
    from geosigns.pipeline import _tour_observations

    def state(observations: gpd.GeoDataFrame) -> Any:
        config = Config().overlay({"localize": {"default_gps_accuracy_m": 7.0}})
        return SimpleNamespace(observations=observations, config=config, need=lambda value, what: value)

    # read back from an empty GeoJSON, a tour's observations have a geometry column only
    empty = _tour_observations("quiet", state(gpd.GeoDataFrame(geometry=[], crs="EPSG:4326")))
    assert empty.empty and list(empty.columns) == ["geometry", "tour"]
    seen = gpd.GeoDataFrame(
        {"gps_accuracy_m": [None, 3.0]}, geometry=gpd.points_from_xy([13.4, 13.4], [52.5, 52.5])
    )
    assert _tour_observations("ride", state(seen))["gps_accuracy_m"].tolist() == [7.0, 3.0]


def test_a_tour_exports_while_the_next_one_detects(
    tour: Path, tmp_path: Path, model_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import geosigns.export as export

    export_begun, detecting_meanwhile = threading.Event(), threading.Event()
    overlapped: list[bool] = []
    real_run, real_write = cluster.DetectRunner.run, export.write_outputs

    def run(self: cluster.DetectRunner, images_dir: Path, *args: Any, **kwargs: Any) -> Any:
        if "again" in images_dir.parts:  # the second tour: starts while the first one exports
            export_begun.wait(timeout=20)
            detecting_meanwhile.set()
        yield from real_run(self, images_dir, *args, **kwargs)

    def write(out_dir: Path, runs: dict[str, Any], *args: Any, **kwargs: Any) -> dict[str, Path]:
        if list(runs) == ["ride"]:  # serially, nothing would detect while this waits
            export_begun.set()
            overlapped.append(detecting_meanwhile.wait(timeout=20))
        return real_write(out_dir, runs, *args, **kwargs)

    monkeypatch.setattr(cluster.DetectRunner, "run", run)
    monkeypatch.setattr(export, "write_outputs", write)
    second = Path(shutil.copytree(tour, tmp_path / "again" / "ride"))
    result = process([tour, second], tmp_path / "all", model_path=model_path)
    assert sorted(result.tours) == ["ride", "ride-2"] and not result.failed
    assert overlapped == [True]
    assert (tmp_path / "all" / "ride" / "tour.rrd").exists() and (
        tmp_path / "all" / "ride-2" / "tour.rrd"
    ).exists()


def _cli(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_cli_process_prints_a_summary_and_json(tour: Path, done: Path, model_path: Path) -> None:
    code, stdout, _ = _cli("process", str(tour), "--model", str(model_path), "-o", str(done))
    assert code == 0
    assert "detect" in stdout and "(reused)" in stdout and f"results in {done}" in stdout
    code, stdout, _ = _cli(
        "process", str(tour), "--model", str(model_path), "-o", str(done), "--format", "json"
    )
    assert code == 0
    doc = json.loads(stdout)
    assert all(doc["tours"]["ride"][stage]["reused"] for stage in STAGES)
    assert doc["outputs"]["signs.osm"] == str(done / "signs.osm")


@pytest.mark.parametrize(
    ("spoil", "message"),
    [
        (lambda tour: (tour / "gps.csv").unlink(), "gps"),
        (lambda tour: (tour / "tour.toml").write_text("[filter]\nbump_kk = 1\n"), "bump_kk"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_1(
    tour: Path,
    tmp_path: Path,
    model_path: Path,
    spoil: Callable[[Path], None],
    message: str,
) -> None:
    spoil(tour)
    code, stdout, stderr = _cli("process", str(tour), "--model", str(model_path), "-o", str(tmp_path / "out"))
    assert code == 1 and stdout == ""
    assert stderr.startswith("Error: tour ride: ") and message in stderr and stderr.count("\n") == 1
    assert not (tmp_path / "out" / "signs.geojson").exists()


def test_cli_refuses_to_overwrite_other_results(tour: Path, tmp_path: Path, model_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "signs.gpkg").write_text("someone else's file")
    (out / "frames.csv").write_text("file,time_s\n")
    code, _, stderr = _cli("process", str(tour), "--model", str(model_path), "-o", str(out))
    assert code == 1 and "--force" in stderr
    assert (out / "signs.gpkg").read_text() == "someone else's file"
    assert sorted(p.name for p in out.iterdir()) == ["frames.csv", "signs.gpkg"]


@pytest.mark.parametrize("workers", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_dask_workers_find_the_same_boxes_as_one_process(
    tour: Path,
    first_run: Run,
    tmp_path: Path,
    model_path: Path,
    workers: int,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A local cluster (--workers N) sends chunks of frames out and records them as they come back.

    The client only checks the model and reads its catalogue: on the CPU, also where a GPU is there
    (faked in this process only; the workers are processes of their own, which see none and use the CPU)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)  # a model loaded on cuda here fails
    result = process([tour], tmp_path / "parallel", model_path=model_path, workers=workers)
    assert result.tours["ride"]["detect"]["workers"] == workers
    assert result.tours["ride"]["detect"]["devices"] == ["cpu"]
    serial = pd.read_csv(first_run.out / "detections.csv")
    parallel = pd.read_csv(tmp_path / "parallel" / "detections.csv")
    pd.testing.assert_frame_equal(serial, parallel)  # same rows, in the order of the kept frames


def test_a_refusal_at_a_later_stage_comes_before_the_first_stage_writes(
    tour: Path, tmp_path: Path, model_path: Path, detect_calls: list[list[str]]
) -> None:
    """A folder holding another run's signs (a fusion of several tours, say): detection had run and
    written frames.csv, filter.csv and detections.csv into it before localize refused."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "signs.geojson").write_text('{"type": "FeatureCollection", "features": []}')
    with pytest.raises(
        OutputExistsError,
        match=r"signs\.geojson exists, but no reports/localize\.json says geosigns made it \(stage",
    ):
        process([tour], out, model_path=model_path)
    assert sorted(p.name for p in out.iterdir()) == ["signs.geojson"] and detect_calls == []


def test_output_inside_a_file_or_on_the_tour_is_refused_in_one_line(tour: Path, tmp_path: Path) -> None:
    (tmp_path / "plain-file").write_text("x")
    code, _, stderr = _cli("process", str(tour), "-o", str(tmp_path / "plain-file" / "out"))
    assert code == 1 and stderr.startswith("Error: cannot read or write") and stderr.count("\n") == 1
    frames_csv = (tour / "frames.csv").read_bytes()
    code, _, stderr = _cli("process", str(tour), "-o", str(tour))
    assert code == 2 and "is a tour folder" in stderr
    assert (tour / "frames.csv").read_bytes() == frames_csv
    # filter and localize write frames.csv too: --force had replaced the tour's own with ingest's
    detections = tmp_path / "detections.csv"
    detections.write_text("file,class,score,x1,y1,x2,y2\n")
    for command in (["filter", str(tour)], ["localize", str(tour), "--detections", str(detections)]):
        code, _, stderr = _cli(*command, "-o", str(tour / "."), "--force")
        assert code == 2 and "is the tour folder" in stderr and stderr.count("\n") == 1, command
        assert (tour / "frames.csv").read_bytes() == frames_csv


def test_a_file_that_is_no_model_fails_before_detection_starts(tour: Path, tmp_path: Path) -> None:
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a model")
    out = tmp_path / "out"
    code, _, stderr = _cli("process", str(tour), "--model", str(junk), "-o", str(out))
    assert code == 1 and "is not a geosigns detector model" in stderr and stderr.count("\n") == 1
    assert not (out / "cache").exists() and not (out / "detections.csv").exists()


def test_a_tour_where_nothing_is_kept_still_gets_every_output(
    tour: Path, tmp_path: Path, model_path: Path, detect_calls: list[list[str]]
) -> None:
    toml = (tour / "tour.toml").read_text().replace("bump_k = 1.2", "bump_k = 1000.0")
    (tour / "tour.toml").write_text(
        toml.replace("speed_drop_threshold_mps2 = 0.1", "speed_drop_threshold_mps2 = 1e6")
    )
    out = tmp_path / "out"
    # only the paper's fixed thresholds can keep nothing (adaptive keeps a share of every tour)
    result = process([tour], out, model_path=model_path, overrides={"filter": {"mode": "motion"}})
    reports = result.tours["ride"]
    assert reports["filter"]["kept"] == 0 and reports["detect"]["detections"] == 0 and detect_calls == []
    assert reports["localize"]["signs"] == 0
    assert ET.parse(out / "signs.osm").getroot().findall("node") == []
    assert dict(pyogrio.list_layers(out / "signs.gpkg").tolist())["signs"] == "Point"
    assert len(gpd.read_file(out / "signs.gpkg", layer="frames")) == 24
    assert (out / "tour.rrd").read_bytes()[:3] == b"RRF"


def test_every_stage_reports_frames_per_second(first_run: Run) -> None:
    reports = first_run.result.tours["ride"]
    kept = reports["filter"]["kept"]
    for stage in STAGES:
        report = reports[stage]
        frames = kept if stage == "detect" else 24
        # wall_s is rounded to 1 ms and frames_per_s to 0.01: both come from one clock reading
        low, high = frames / (report["wall_s"] + 0.0005), frames / max(report["wall_s"] - 0.0005, 1e-9)
        assert low - 0.005 <= report["frames_per_s"] <= high + 0.005
    summary = first_run.result.summary()
    assert summary.count("frames/s") == len(STAGES)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA GPU")
def test_auto_device_detects_on_the_cpu_without_a_gpu(
    tour: Path, first_run: Run, tmp_path: Path, model_path: Path, done: Path
) -> None:
    """first_run detected with --device cpu; auto (the CPU on a machine without GPU) finds the same
    boxes, and the device is no input of the cache: a finished run resumes under another one."""
    result = process([tour], tmp_path / "auto", model_path=model_path, device="auto")
    assert not result.tours["ride"]["detect"]["reused"]
    assert json.loads((tmp_path / "auto" / "reports" / "detect.json").read_text())["devices"] == ["cpu"]
    expected = pd.read_csv(first_run.out / "detections.csv")
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "auto" / "detections.csv"), expected)
    resumed = process([tour], done, model_path=model_path, device="auto")
    assert all(r["reused"] for r in resumed.tours["ride"].values())


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA GPU")
@pytest.mark.parametrize("where", [[], ["--workers", "1"]], ids=["here", "local-workers"])
def test_cli_cuda_without_a_gpu_is_a_one_line_error(
    tour: Path, tmp_path: Path, model_path: Path, where: list[str]
) -> None:
    """Before any stage writes, with local workers too (their client loads the model on the CPU)."""
    out = tmp_path / "out"
    code, _, stderr = _cli(
        "process", str(tour), "--model", str(model_path), "-o", str(out), "--device", "cuda", *where
    )
    assert code == 1 and "--device cuda" in stderr and "--device cpu" in stderr and stderr.count("\n") == 1
    assert not out.exists()


def test_cli_workers_and_scheduler_exclude_each_other(tour: Path, tmp_path: Path) -> None:
    args = ["process", str(tour), "-o", str(tmp_path / "out"), "--workers", "2"]
    code, _, stderr = _cli(*args, "--scheduler", "tcp://127.0.0.1:8786")
    assert code == 2 and "--workers and --scheduler" in stderr and not (tmp_path / "out").exists()


def _broken(tour: Path, name: str) -> Path:
    bad = Path(shutil.copytree(tour, tour.parent / name))
    (bad / "gps.csv").unlink()
    return bad


def test_a_failing_tour_is_skipped_and_the_others_fused(
    tour: Path, first_run: Run, tmp_path: Path, model_path: Path, detect_calls: list[list[str]]
) -> None:
    bad = _broken(tour, "bad")
    out = tmp_path / "all"
    shutil.copytree(first_run.out, out / "ride")  # the good tour is done: only the fusion runs
    result = process([bad, tour], out, model_path=model_path)
    assert list(result.tours) == ["ride"] and list(result.failed) == ["bad"] and detect_calls == []
    assert "gps" in result.failed["bad"]
    assert result.fused is not None and result.fused["tours"] == 1 and result.fused["failed_tours"] == ["bad"]
    assert "bad: skipped: " in result.summary() and result.to_json()["failed"] == result.failed
    assert len(gpd.read_file(out / "signs.geojson")) == first_run.result.tours["ride"]["localize"]["signs"]

    shutil.rmtree(bad)  # fixed: the fusion of the good tours alone is replaced without --force
    shutil.copytree(tour, bad)
    shutil.copytree(first_run.out, out / "bad", dirs_exist_ok=True)
    other = Path(shutil.copytree(tour, tour.parent / "other"))
    shutil.copytree(first_run.out, out / "other")
    with pytest.raises(OutputExistsError, match="made from other inputs"):  # not this batch's fusion
        process([other, tour], out, model_path=model_path)
    again = process([bad, tour], out, model_path=model_path)
    assert again.failed == {} and again.fused is not None and again.fused["tours"] == 2
    assert again.fused["failed_tours"] == [] and not again.fused["reused"]
    assert again.fused["tour_names"] == ["bad", "ride"]


def test_cli_some_tours_failing_exits_3_naming_each(
    tour: Path, first_run: Run, tmp_path: Path, model_path: Path
) -> None:
    bad = _broken(tour, "bad")
    out = tmp_path / "all"
    shutil.copytree(first_run.out, out / "ride")
    code, stdout, stderr = _cli("process", str(bad), str(tour), "--model", str(model_path), "-o", str(out))
    assert code == 3 and "1 of 2 tours:" in stdout and f"results in {out}" in stdout
    # a warning as the tour fails (a season's batch runs long), the error line at the end
    errors = [line for line in stderr.splitlines() if line.startswith("Error: ")]
    assert len(errors) == 1 and errors[0].startswith("Error: tour bad: ") and "gps" in errors[0]
    assert stderr.splitlines()[-1] == errors[0] and (out / "signs.osm").exists()


def test_a_tour_that_hits_a_bug_is_skipped_as_one_and_the_others_fused(
    tour: Path, first_run: Run, tmp_path: Path, model_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    buggy = Path(shutil.copytree(tour, tour.parent / "buggy"))
    real = ingest_stage.load_tour

    def load(tour_dir: Path) -> Any:
        if Path(tour_dir).name == "buggy":
            raise ZeroDivisionError("a ride no test had")
        return real(tour_dir)

    monkeypatch.setattr(ingest_stage, "load_tour", load)
    out = tmp_path / "all"
    shutil.copytree(first_run.out, out / "ride")
    result = process([buggy, tour], out, model_path=model_path)
    assert list(result.tours) == ["ride"] and list(result.failed) == ["buggy"]
    assert result.failed["buggy"].startswith("internal error (ZeroDivisionError: a ride no test had)")
    assert "please report it" in result.failed["buggy"] and (out / "signs.geojson").exists()
    with pytest.raises(ZeroDivisionError):  # one tour alone: the CLI's fail_cleanly names the bug
        process([buggy], tmp_path / "alone", model_path=model_path)


def test_a_tour_whose_output_folder_cannot_be_written_is_skipped_without_calling_it_a_bug(
    tour: Path, first_run: Run, tmp_path: Path, model_path: Path
) -> None:
    other = Path(shutil.copytree(tour, tour.parent / "other"))
    out = tmp_path / "all"
    shutil.copytree(first_run.out, out / "ride")
    (out / "other").write_text("a file where the tour's output folder goes")
    result = process([other, tour], out, model_path=model_path)
    assert list(result.tours) == ["ride"] and list(result.failed) == ["other"]
    assert result.failed["other"].startswith(f"cannot read or write {out / 'other'}")
    assert "bug" not in result.failed["other"]


def test_one_tour_given_twice_is_refused_before_anything_is_written(tour: Path, tmp_path: Path) -> None:
    # fused with itself, one recording would count as two passes of every sign
    code, _, stderr = _cli(
        "process",
        str(tour),
        str(tour.parent / ".." / tour.parent.name / tour.name),
        "-o",
        str(tmp_path / "out"),
    )
    assert code == 2 and "is given twice" in stderr and "Traceback" not in stderr
    assert not (tmp_path / "out").exists()


def test_cli_every_tour_failing_exits_1_naming_each(tour: Path, tmp_path: Path, model_path: Path) -> None:
    bad, worse = _broken(tour, "bad"), _broken(tour, "worse")
    code, stdout, stderr = _cli(
        "process", str(bad), str(worse), "--model", str(model_path), "-o", str(tmp_path / "out")
    )
    assert code == 1 and stdout == ""
    errors = [line for line in stderr.splitlines() if line.startswith("Error: ")]
    assert len(errors) == 2 and errors[0].startswith("Error: tour bad: ") and "gps" in errors[0]
    assert errors[1].startswith("Error: tour worse: ")


def test_unreadable_frames_are_skipped_and_decoding_runs_ahead_in_a_thread(
    tour: Path,
    first_run: Run,
    tmp_path: Path,
    model_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
) -> None:
    kept = [f for call in first_run.calls for f in call]
    frame = tour / "images" / kept[1]
    data = bytearray(frame.read_bytes())  # a sound header (ingest keeps it), a bogus Huffman table
    dht = data.find(b"\xff\xc4")
    data[dht + 5 : dht + 21] = b"\xff" * 16
    frame.write_bytes(bytes(data))
    threads: list[str] = []
    decode = cluster.decode_frames

    def noting_thread(frames: list[cluster.Frame]) -> list[cluster.Decoded]:
        threads.append(threading.current_thread().name)
        return decode(frames)

    monkeypatch.setattr(cluster, "decode_frames", noting_thread)
    with caplog.at_level(logging.WARNING, logger="geosigns"):
        result = process([tour], tmp_path / "out", model_path=model_path)
    detect = result.tours["ride"]["detect"]
    assert detect["unreadable_frames"] == [kept[1]] and detect["frames"] == len(kept)
    assert f"skipping cannot read image {tour / 'images' / kept[1]}" in caplog.text
    assert threads and all(name.startswith("geosigns-decode") for name in threads)
    ours = pd.read_csv(tmp_path / "out" / "detections.csv")
    theirs = pd.read_csv(first_run.out / "detections.csv")
    pd.testing.assert_frame_equal(ours, theirs[theirs["file"] != kept[1]].reset_index(drop=True))


def test_the_summary_lists_what_ingest_repaired_or_left_out(tmp_path: Path) -> None:
    problems = [f"problem {i}" for i in range(7)]
    ingest = {"frames": 30, "gps_fixes": 35, "problems": problems, "wall_s": 0.1}
    summary = ProcessResult(tmp_path, tours={"ride": {"ingest": ingest}}).summary().splitlines()
    at = summary.index("  problems  7 (reports/ingest.json)")
    assert summary[at + 1 : at + 7] == [*(f"    - problem {i}" for i in range(5)), "    ... and 2 more"]
    clean = ProcessResult(tmp_path, tours={"ride": {"ingest": {**ingest, "problems": []}}}).summary()
    assert "problems" not in clean


def test_the_summary_says_when_repeat_passes_widened_the_radii(tmp_path: Path) -> None:
    fused = {"tours": 2, "observations": 90, "signs": 30, "repeat_pass_pairs": 60, "accuracy_factor": 1.0}
    plain = ProcessResult(tmp_path, tours={}, fused=fused).summary()
    assert "observations fused into 30 signs" in plain and "accuracy_m ×" not in plain
    widened = ProcessResult(tmp_path, tours={}, fused={**fused, "accuracy_factor": 1.42}).summary()
    assert "accuracy_m × 1.42: the GPS accuracy 60 pairs of repeat passes measured" in widened
    several = ProcessResult(tmp_path, tours={}, fused={**fused, "signs_of_several_passes": 27}).summary()
    assert "fused into 30 signs, 27 of them seen on several passes" in several
