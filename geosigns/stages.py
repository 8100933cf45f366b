"""The stages of one tour as a table: name, artifacts, what their fingerprint hashes, run, reload.

ingest → filter → detect (kept frames only) → localize → export. :func:`run_stages` is the one loop
that fingerprints a stage's inputs (chained to the stage before, with the geosigns version), asks the
:class:`~geosigns.dataset.TourDataset` whether to reuse, redo or refuse, and then either runs the
stage or reads its artifacts back. ``geosigns process`` runs the whole table, ``geosigns filter`` the
first two rows, ``geosigns localize`` ingest + a detections CSV + localize. A new output format is one
entry of :data:`geosigns.export.FORMATS`; a new stage is one :class:`Stage`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from geosigns.config import Config
from geosigns.dataset import (
    DETECTIONS,
    FILTER,
    FRAMES,
    OBSERVATIONS,
    SIGNS,
    TourDataset,
    file_hash,
    fingerprint,
)
from geosigns.errors import GeosignsError, OutputExistsError, TourFormatError
from geosigns.records import DETECTION_COLUMNS

if TYPE_CHECKING:
    import geopandas as gpd

    from geosigns.catalogue import Catalogue
    from geosigns.cluster import DetectRunner
    from geosigns.detect import DetectorModel
    from geosigns.export import TourRun
    from geosigns.records import Tour

log = logging.getLogger(__name__)

DETECT_CHUNK_FRAMES = 4  # frames per task: the unit of caching and of parallel work


class ModelSource:
    """The detector, loaded on first use (a fully resumed run never pays for loading it), and
    identified by its file's content hash, so a replaced model redoes detection."""

    def __init__(self, path: Path | None, device: str = "auto") -> None:
        self.path = None if path is None else Path(path)
        self.device = device
        self._model: DetectorModel | None = None
        self._hash: str | None = None
        self.error: GeosignsError | None = None  # why it did not load: the whole run's problem
        self._loading = threading.Lock()  # the mapping thread (catalogue) and detection may both ask

    @property
    def model(self) -> DetectorModel:
        with self._loading:
            if self.error is not None:
                raise self.error
            if self._model is None:
                import geosigns.detect as detect_stage

                try:
                    self._model = detect_stage.load_model(self.path, self.device)
                except GeosignsError as exc:
                    self.error = exc
                    raise
            return self._model

    @property
    def file(self) -> Path:
        """The model file itself (a model folder holds it), whose bytes dask workers get."""
        from geosigns.detect.model import MODEL_FILE, default_model_path

        path = default_model_path() if self.path is None else self.path
        return path / MODEL_FILE if path.is_dir() else path

    @property
    def catalogue(self) -> Catalogue:
        return self.model.catalogue

    @property
    def identity(self) -> str:
        """What the detections depend on: the model file's SHA-256 (its path where it is missing, so
        that loading it fails with the model's own message)."""
        if self._hash is None:
            self._hash = file_hash(self.file) if self.file.is_file() else str(self.file)
        return self._hash


@dataclass
class TourState:
    """One tour's data as the stages hand it on, filled row by row (run, or read back on reuse)."""

    name: str
    dataset: TourDataset
    config: Config
    model: ModelSource | None = None  # detect; and the catalogue, unless ``catalogue_override``
    runner: DetectRunner | None = None
    progress: bool = False
    detections_csv: Path | None = None  # the detections-CSV stage's input
    catalogue_override: Catalogue | None = None
    tour: Tour | None = None
    decisions: pd.DataFrame | None = None
    detections: pd.DataFrame | None = None
    observations: gpd.GeoDataFrame | None = None
    signs: gpd.GeoDataFrame | None = None
    fingerprints: dict[str, str] = field(default_factory=dict)
    _csv_detections: pd.DataFrame | None = None

    @property
    def catalogue(self) -> Catalogue:
        if self.catalogue_override is not None:
            return self.catalogue_override
        if self.model is None:
            from geosigns.catalogue import load_catalogue

            self.catalogue_override = load_catalogue()
            return self.catalogue_override
        return self.model.catalogue

    def tour_run(self) -> TourRun:
        """The tables the writers need, once ingest, filter and detect have run or been reused."""
        from geosigns.export import TourRun

        return TourRun(
            self.need(self.tour, "the tour"),
            self.need(self.decisions, "the filter's decisions"),
            self.need(self.detections, "detections"),
        )

    def need(self, value: Any, what: str) -> Any:
        """A value an earlier row of the table provides; a missing one is a table in the wrong order."""
        if value is None:
            raise RuntimeError(f"stage needs {what}: the stage providing it did not run first")
        return value


@dataclass(frozen=True)
class Counts:
    """What a stage reports: its counts, and the frames it handled (for ``frames_per_s``)."""

    n_frames: int | None
    values: dict[str, Any]


@dataclass(frozen=True)
class Stage:
    """One row of the table.

    ``inputs``: what the stage depends on besides the row before (its fingerprint chains to that
    row's). ``prepare``: checks and reads inputs before anything is written (a bad input leaves the
    output folder untouched). ``run``: computes and saves through the dataset, returning the counts.
    ``load``: reads the artifacts back when they are reused. ``check``: refuses, before anything is
    written, what the run would destroy besides the artifacts (given the stage's fingerprint).
    """

    name: str
    artifacts: tuple[str, ...]
    inputs: Callable[[TourState], Any]
    run: Callable[[TourState, str], Counts]
    load: Callable[[TourState], None]
    prepare: Callable[[TourState], None] = lambda state: None
    check: Callable[[TourState, str], None] = lambda state, stage_fp: None


def run_stages(
    state: TourState, stages: Sequence[Stage], after: str | None = None, then: Sequence[Stage] = ()
) -> dict[str, dict[str, Any]]:
    """Run or reuse each stage in order; returns each stage's report (``reused`` says which).

    ``after``: the stage these continue from (already run on ``state``), whose fingerprint theirs chain
    to. ``then``: the stages a later call runs after these; like these, they are checked before anything
    is written, so that a refusal (artifacts of other inputs) leaves the output folder as it was.
    """
    for stage in stages:
        stage.prepare(state)
    upstream = None if after is None else state.fingerprints[after]
    planned = []
    for stage in (*stages, *then):
        upstream = fingerprint(stage.name, upstream, stage.inputs(state))
        state.dataset.check(stage.name, upstream, stage.artifacts)
        stage.check(state, upstream)
        planned.append((stage, upstream))
    reports: dict[str, dict[str, Any]] = {}
    for stage, stage_fp in planned[: len(stages)]:
        started = time.perf_counter()
        plan = state.dataset.plan(stage.name, stage_fp, stage.artifacts)
        if plan.run:
            counts = stage.run(state, stage_fp)
            elapsed_s = time.perf_counter() - started  # one clock reading for wall_s and frames_per_s
            report = dict(counts.values)
            if counts.n_frames is not None:
                report["frames_per_s"] = round(counts.n_frames / elapsed_s, 2) if counts.n_frames else None
            report.update(wall_s=round(elapsed_s, 3), inputs=stage_fp, finished=True)
            reports[stage.name] = {**state.dataset.write_report(stage.name, report), "reused": False}
            log.info("%s: %s", stage.name, {k: v for k, v in report.items() if k != "inputs"})
        else:
            stage.load(state)
            reports[stage.name] = {**(plan.previous or {}), "reused": True}
        state.fingerprints[stage.name] = stage_fp
    return reports


# --- ingest ----------------------------------------------------------------------------------------


def _load_tour(state: TourState) -> None:
    """Ingest always reads the tour: it is cheap, and every later stage needs it in memory."""
    import geosigns.ingest as ingest_stage

    state.tour = ingest_stage.load_tour(state.dataset.tour_dir)


def _tour_tables(tour_dir: Path) -> dict[str, Any]:
    """tour.toml without the stage tables: those are part of the later stages' fingerprints."""
    from geosigns.ingest.canonical import read_tour_toml

    stages = {f.name for f in dataclasses.fields(Config)}
    return {k: v for k, v in read_tour_toml(tour_dir).items() if k not in stages}


def _run_ingest(state: TourState, stage_fp: str) -> Counts:
    tour: Tour = state.need(state.tour, "the tour")
    state.dataset.save_frames(tour.frames)
    return Counts(
        len(tour.frames),
        {
            "frames": len(tour.frames),
            "gps_fixes": len(tour.gps),
            "accelerometer_samples": 0 if tour.accelerometer is None else len(tour.accelerometer),
            "camera_source": tour.camera.source,
            "hfov_deg": tour.camera.hfov_deg,
            "tour_source": tour.source,
            "problems": list(tour.problems),
        },
    )


INGEST = Stage(
    "ingest",
    (FRAMES,),
    inputs=lambda s: [s.dataset.input_files(), _tour_tables(s.dataset.tour_dir)],
    run=_run_ingest,
    load=lambda s: None,
    prepare=_load_tour,
)


# --- filter ----------------------------------------------------------------------------------------


def _run_filter(state: TourState, stage_fp: str) -> Counts:
    import geosigns.filter as filter_stage

    decisions = filter_stage.filter_frames(state.need(state.tour, "the tour"), state.config.filter)
    state.dataset.save_filter(decisions)
    state.decisions = decisions
    report = filter_stage.filter_report(decisions)
    if not report["kept"]:
        log.warning("%s: the filter kept no frame: %s", state.name, filter_stage.describe(report))
    counts = ("mode", "cues", "frames", "kept", "reduction_factor", "threshold_score", "reasons")
    return Counts(len(decisions), {k: report[k] for k in counts})


def _load_filter(state: TourState) -> None:
    state.decisions = state.dataset.load_filter()


FILTER_STAGE = Stage(
    "filter",
    (FILTER,),
    inputs=lambda s: dataclasses.asdict(s.config.filter),
    run=_run_filter,
    load=_load_filter,
)


# --- detect: the model on the kept frames, with a per-frame cache -----------------------------------


def _run_detect(state: TourState, stage_fp: str) -> Counts:
    decisions = state.need(state.decisions, "the filter's decisions")
    runner: DetectRunner = state.need(state.runner, "a detection runner")
    kept = decisions.loc[decisions["keep"].astype(bool), "file"].astype(str).tolist()
    detected = _detect(state, stage_fp, kept)
    detections = detected.boxes
    state.dataset.save_detections(detections)
    if state.dataset.persistent:
        _drop_cache(state.dataset.detection_cache(stage_fp))
    state.detections = detections
    return Counts(
        len(kept) - detected.n_cached,
        {
            "frames": len(kept),
            "frames_from_cache": detected.n_cached,
            "unreadable_frames": detected.unreadable,
            "frames_with_detections": int(detections["file"].nunique()),
            "detections": len(detections),
            "per_class": detections["class"].value_counts().to_dict(),
            "workers": runner.workers,
            "scheduler": runner.scheduler,
            "devices": detected.devices,
        },
    )


def _load_detections(state: TourState) -> None:
    state.detections = state.dataset.load_detections()


def _check_cache(state: TourState, stage_fp: str) -> None:
    """An interrupted run's cache of other inputs (another model or [detect] setting) is hours of
    detection: dropped with --force only."""
    dataset = state.dataset
    if not dataset.persistent or dataset.force:
        return
    for other in dataset.other_detection_caches(stage_fp):
        if other.stat().st_size:
            raise OutputExistsError(
                f"{other} holds frames an interrupted run detected with other inputs (another model or "
                "[detect] setting); rerun with those, or pass --force to drop them and detect anew"
            )


DETECT = Stage(
    "detect",
    (DETECTIONS,),
    inputs=lambda s: [dataclasses.asdict(s.config.detect), s.need(s.model, "a model").identity],
    run=_run_detect,
    load=_load_detections,
    check=_check_cache,
)


@dataclass(frozen=True)
class _Detected:
    boxes: pd.DataFrame  # DETECTION_COLUMNS, in the order of the frames asked for
    n_cached: int  # frames taken from an interrupted run's cache
    unreadable: list[str]  # frames that did not decode (a warning names each)
    devices: list[str]  # where the network ran in this run


def _detect(state: TourState, stage_fp: str, files: list[str]) -> _Detected:
    """Detect on ``files``, appending each finished chunk to the cache and skipping frames already in it.

    Only this process writes the cache, one chunk per result and each frame keyed by name, so chunks
    finishing in any order (or a chunk dask redid after a worker died) give each frame exactly once.
    """
    from tqdm import tqdm

    dataset, model, runner = (
        state.dataset,
        state.need(state.model, "a model"),
        state.need(state.runner, "a detection runner"),
    )
    cache = dataset.detection_cache(stage_fp) if dataset.persistent else None
    if cache is not None:
        for stale in dataset.other_detection_caches(stage_fp):
            stale.unlink()  # made with other inputs (empty, or --force: _check_cache refused the rest)
        if dataset.force:
            cache.unlink(missing_ok=True)
    done = _read_cache(cache)
    todo = [f for f in files if f not in done]
    n_cached = len(files) - len(todo)
    if n_cached:
        log.info("detect: %d of %d frames from the cache of an earlier run", n_cached, len(files))
    chunks = [todo[i : i + DETECT_CHUNK_FRAMES] for i in range(0, len(todo), DETECT_CHUNK_FRAMES)]
    if chunks:
        model.model  # noqa: B018 - a missing or broken model fails here, before any worker starts
    bar = tqdm(
        total=len(files),
        initial=n_cached,
        unit="frame",
        desc="detect",
        disable=None if state.progress else True,
    )
    devices: set[str] = set()
    with _cache_writer(cache) as write, bar:
        for chunk, result in runner.run(dataset.images_dir, chunks, state.config.detect):
            unreadable = set(result.unreadable)
            for name in sorted(unreadable):  # as detect_images words it
                log.warning(
                    "skipping cannot read image %s: missing or not a JPEG/PNG/PPM file",
                    dataset.images_dir / name,
                )
            columns = list(DETECTION_COLUMNS[1:])
            by_file = {f: b[columns].to_numpy().tolist() for f, b in result.boxes.groupby("file", sort=False)}
            lines = []
            for file in chunk:
                if file in done:
                    continue  # recorded already: never twice
                done[file] = {"file": file, "boxes": by_file.get(file, []), "unreadable": file in unreadable}
                lines.append(json.dumps(done[file]) + "\n")
            write("".join(lines))
            devices.add(result.device)
            bar.update(len(lines))
    rows = [[file, *box] for file in files for box in done[file]["boxes"]]
    table = pd.DataFrame(rows, columns=list(DETECTION_COLUMNS)).astype(
        {"file": str, "class": str, "score": float, "x1": float, "y1": float, "x2": float, "y2": float}
    )
    return _Detected(table, n_cached, [f for f in files if done[f]["unreadable"]], sorted(devices))


@contextlib.contextmanager
def _cache_writer(cache: Path | None) -> Any:
    """A function appending (and flushing) lines to the cache; a no-op without an output folder."""
    if cache is None:
        yield lambda text: None
        return
    cache.parent.mkdir(parents=True, exist_ok=True)
    with cache.open("a", encoding="utf-8") as fh:

        def write(text: str) -> None:
            fh.write(text)
            fh.flush()

        yield write


def _drop_cache(path: Path) -> None:
    path.unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        path.parent.rmdir()  # only when empty


def _read_cache(path: Path | None) -> dict[str, dict[str, Any]]:
    """Frames already detected; a line cut off by an interrupt is ignored (that frame is redone)."""
    done: dict[str, dict[str, Any]] = {}
    if path is None or not path.exists():
        return done
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            entry = json.loads(line)
            done[str(entry["file"])] = {
                "file": str(entry["file"]),
                "boxes": list(entry["boxes"]),
                "unreadable": bool(entry.get("unreadable", False)),
            }
        except (ValueError, KeyError, TypeError):
            continue
    return done


# --- detect from a CSV (``geosigns localize --detections``) ----------------------------------------


def _read_detections_csv(state: TourState) -> None:
    """The CSV, its files named as the tour names its frames; one of no frame of the tour is refused
    here, before anything is written."""
    from geosigns.localize.project import read_detections

    csv = state.need(state.detections_csv, "a detections CSV")
    detections = read_detections(csv, state.catalogue)
    frames = set(state.need(state.tour, "the tour").frames["file"])
    names = {f: _frame_name(f, frames, state.dataset.images_dir) for f in detections["file"].unique()}
    detections = detections.assign(file=detections["file"].map(names))
    if len(detections) and not detections["file"].isin(frames).any():
        raise TourFormatError(
            f"none of the {len(detections)} detections in {csv} is of a frame of this tour (first file: "
            f"{detections['file'].iat[0]!r}); its file column must name the tour's frames, relative to "
            f"{state.dataset.images_dir} or as paths to them, as `geosigns detect` prints them"
        )
    state._csv_detections = detections


def _frame_name(file: str, frames: set[str], images_dir: Path) -> str:
    """A detections CSV's file as the tour names its frames (relative to images/): `geosigns detect`
    prints the paths it was given (``TOUR/images/frame.jpg``, absolute or relative to here)."""
    if file in frames:
        return file
    try:
        return Path(file).resolve().relative_to(images_dir.resolve()).as_posix()
    except (ValueError, OSError):
        return file


def _run_detections_csv(state: TourState, stage_fp: str) -> Counts:
    detections: pd.DataFrame = state.need(state._csv_detections, "the detections CSV")
    tour: Tour = state.need(state.tour, "the tour")
    known = detections["file"].isin(set(tour.frames["file"]))
    unknown = sorted(set(detections.loc[~known, "file"]))
    detections = detections.loc[known].reset_index(drop=True)  # reported once, here
    state.dataset.save_detections(detections)
    state.detections = detections
    return Counts(
        None,
        {
            "source": str(state.detections_csv),
            "detections": len(detections),
            "skipped_detections": int((~known).sum()),
            "skipped_files": unknown[:20],
        },
    )


DETECTIONS_CSV = Stage(
    "detect",
    (DETECTIONS,),
    inputs=lambda s: [
        file_hash(s.need(s.detections_csv, "a detections CSV")),
        [dataclasses.asdict(c) for c in s.catalogue.signs],
    ],
    run=_run_detections_csv,
    load=_load_detections,
    prepare=_read_detections_csv,
)


# --- localize --------------------------------------------------------------------------------------


def _run_localize(state: TourState, stage_fp: str) -> Counts:
    import geosigns.localize as localize_stage

    tour: Tour = state.need(state.tour, "the tour")
    detections = state.need(state.detections, "detections")
    observations, signs = localize_stage.localize(tour, detections, state.catalogue, state.config.localize)
    state.dataset.save_observations(observations)
    state.dataset.save_signs(signs)
    state.observations, state.signs = observations, signs
    return Counts(
        len(tour.frames),
        {
            "detections": len(detections),
            "observations": len(observations),
            "signs": len(signs),
            **localize_stage.fusion_counts(observations, signs),
        },
    )


def _load_localize(state: TourState) -> None:
    state.observations, state.signs = state.dataset.load_observations(), state.dataset.load_signs()


LOCALIZE = Stage(
    "localize",
    (OBSERVATIONS, SIGNS),
    inputs=lambda s: dataclasses.asdict(s.config.localize),
    run=_run_localize,
    load=_load_localize,
)


# --- export ----------------------------------------------------------------------------------------


def _run_export(state: TourState, stage_fp: str) -> Counts:
    from geosigns.export import write_outputs

    run = state.tour_run()
    signs = state.need(state.signs, "signs")
    written = write_outputs(
        state.need(state.dataset.out_dir, "an output folder"),
        {state.name: run},
        signs,
        state.need(state.observations, "observations"),
        state.catalogue,
    )
    return Counts(
        len(run.tour.frames), {"signs": len(signs), "files": sorted(p.name for p in written.values())}
    )


def _export_artifacts() -> tuple[str, ...]:
    from geosigns.export import FORMATS

    return tuple(f.file for f in FORMATS)


EXPORT = Stage("export", _export_artifacts(), inputs=lambda s: None, run=_run_export, load=lambda s: None)

PROCESS = (INGEST, FILTER_STAGE, DETECT, LOCALIZE, EXPORT)
"""``geosigns process``: the whole table; in a batch, a tour's mapping rows (``PROCESS[3:]``) run in a
thread while the next tour detects."""
FILTER_ONLY = (INGEST, FILTER_STAGE)
"""``geosigns filter``."""
LOCALIZE_CSV = (INGEST, DETECTIONS_CSV, LOCALIZE)
"""``geosigns localize --detections CSV``."""
