"""``process``: the stages in order, each persisted through TourStore so a run can be resumed.

ingest → filter → detect (kept frames only) → localize → export. Each stage records a fingerprint
of its inputs (the tour's files, its config section, the model, the upstream stage's fingerprint)
in ``OUT/reports/<stage>.json``. On a rerun without ``force``:

- a stage whose artifacts exist and whose fingerprint matches is skipped and its artifacts reused;
- a stage whose artifacts exist but were made from other inputs stops the run with an
  OutputExistsError (nothing is overwritten silently) — pass ``force`` to redo every stage;
- detection keeps a per-frame cache (``OUT/cache/detections-<fingerprint>.jsonl``, one line per
  frame, appended as frames finish), so an interrupted run only detects the frames still missing.

Ingest runs every time: it is cheap and every later stage needs the in-memory tour; its artifact
``frames.csv`` is what is reused or refused like the others. Several tours give one output folder
per tour (``OUT/<tour name>/``) plus the signs of all tours fused again in ``OUT/``. A tour that fails
(a GeosignsError in any stage) is reported and skipped, so one broken ride does not stop a season's
batch; problems of the whole run (the model, the dask cluster) still stop it.

Where detection runs (this process, a local dask cluster, a running scheduler) is geosigns/cluster.py.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from geosigns.cluster import ClusterError, DetectRunner
from geosigns.config import Config
from geosigns.errors import GeosignsError, OutputExistsError
from geosigns.export import GPKG_NAME, OSM_NAME, RRD_NAME, TourRun, write_outputs
from geosigns.export.geojson import read_geojson, write_geojson
from geosigns.records import CRS, DETECTION_COLUMNS
from geosigns.store import TourStore

if TYPE_CHECKING:
    import geopandas as gpd

    from geosigns.catalogue import Catalogue
    from geosigns.detect import DetectorModel
    from geosigns.records import Tour

log = logging.getLogger(__name__)

STAGES = ("ingest", "filter", "detect", "localize", "export")
FRAMES_NAME, FILTER_NAME, DETECTIONS_NAME = "frames.csv", "filter.csv", "detections.csv"
OBSERVATIONS_NAME, SIGNS_NAME = "observations.geojson", "signs.geojson"
ARTIFACTS = {
    "ingest": (FRAMES_NAME,),
    "filter": (FILTER_NAME,),
    "detect": (DETECTIONS_NAME,),
    "localize": (OBSERVATIONS_NAME, SIGNS_NAME),
    "export": (GPKG_NAME, OSM_NAME, RRD_NAME),
    "fuse": (OBSERVATIONS_NAME, SIGNS_NAME, GPKG_NAME, OSM_NAME),
}
DETECT_CHUNK_FRAMES = 4  # frames per task: the unit of caching and of parallel work


class ToursFailedError(GeosignsError):
    """Every tour of a batch failed; ``failed`` holds each tour's one-line message."""

    def __init__(self, failed: dict[str, str]) -> None:
        self.failed = dict(failed)
        super().__init__(
            f"all {len(failed)} tours failed: "
            + "; ".join(f"{name}: {message}" for name, message in failed.items())
        )


@dataclass(frozen=True)
class ProcessResult:
    """What ``process`` did: per tour, each stage's report (``reused`` says whether it was skipped);
    ``failed``: the tours skipped because of an error, with its message."""

    out_dir: Path
    tours: dict[str, dict[str, dict[str, Any]]]
    fused: dict[str, Any] | None = None
    outputs: dict[str, Path] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "out_dir": str(self.out_dir),
            "tours": self.tours,
            "fused": self.fused,
            "outputs": {name: str(path) for name, path in self.outputs.items()},
            "failed": self.failed,
        }

    def summary(self) -> str:
        """A few lines for the terminal: per tour and stage the main counts, then where the results are."""
        lines = []
        for name, stages in self.tours.items():
            lines.append(f"{name}:")
            for stage, report in stages.items():
                counts = ", ".join(f"{k} {_plain(report[k])}" for k in _SUMMARY_KEYS[stage] if k in report)
                how = "reused" if report.get("reused") else f"{report.get('wall_s', 0):.1f} s"
                if not report.get("reused") and report.get("frames_per_s") is not None:
                    how += f", {report['frames_per_s']:g} frames/s"
                lines.append(f"  {stage:<9} {counts} ({how})")
        for name, message in self.failed.items():
            lines.append(f"{name}: skipped: {message}")
        if self.fused is not None:
            n_obs, n_signs = self.fused.get("observations"), self.fused.get("signs")
            n_tours, n_given = self.fused.get("tours"), len(self.tours) + len(self.failed)
            lines.append(f"{n_tours} of {n_given} tours: {n_obs} observations fused into {n_signs} signs")
        lines.append(f"results in {self.out_dir}: " + ", ".join(sorted(self.outputs)))
        return "\n".join(lines)


def _plain(value: Any) -> str:
    return ", ".join(map(str, value)) if isinstance(value, list) else str(value)


_SUMMARY_KEYS = {
    "ingest": ("frames", "gps_fixes"),
    "filter": ("frames", "kept"),
    "detect": ("frames", "detections", "frames_from_cache"),
    "localize": ("observations", "signs"),
    "export": ("files",),
}


def process(
    tour_dirs: Sequence[Path],
    out_dir: Path,
    config: Config | None = None,
    *,
    model_path: Path | None = None,
    force: bool = False,
    workers: int = 0,
    scheduler: str | None = None,
    device: str = "auto",
    progress: bool = False,
) -> ProcessResult:
    """Run every stage on each tour. Detection runs in this process, or with ``workers`` > 0 on a local
    dask cluster of that many processes, or on the dask scheduler at ``scheduler`` (``tcp://host:port``);
    ``device`` (auto, cpu, cuda) is where the network runs, on the workers too.

    Returns the per-stage reports. A tour that fails is skipped and named in ``failed`` when other tours
    succeed; a single tour's error, or every tour failing (ToursFailedError), raises. Raises
    GeosignsError subclasses with a one-line message.
    """
    if not tour_dirs:
        raise GeosignsError("no tour given; pass at least one TOUR_DIR")
    if workers < 0:
        raise GeosignsError(f"--workers must be 0 (in-process) or more, not {workers}")
    if workers and scheduler:
        raise GeosignsError("--workers and --scheduler exclude each other; pass one of them")
    base = config or Config()
    out_dir = Path(out_dir)
    names = _tour_names([Path(t) for t in tour_dirs])
    # with a remote scheduler the workers pick their device; here the model only has to load
    model = _LazyModel(model_path, "cpu" if scheduler else device)
    runner = DetectRunner(
        lambda: model.model, model.file, workers=workers, scheduler=scheduler, device=device
    )
    try:
        with runner:
            return _process(names, out_dir, base, model, force, runner, progress)
    except OSError as exc:  # a full disk, a read-only or vanished folder: not a bug, say what failed
        where = exc.filename or out_dir
        raise GeosignsError(f"cannot read or write {where}: {exc.strerror or exc}") from exc


def _process(
    names: dict[str, Path],
    out_dir: Path,
    base: Config,
    model: _LazyModel,
    force: bool,
    runner: DetectRunner,
    progress: bool,
) -> ProcessResult:
    outs = {name: out_dir if len(names) == 1 else out_dir / name for name in names}
    tours = {tour_dir.resolve() for tour_dir in names.values()}
    clash = [out for out in (out_dir, *outs.values()) if out.resolve() in tours]
    if clash:
        raise GeosignsError(
            f"output folder {clash[0]} is a tour folder: its frames.csv would be overwritten; "
            "choose another -o folder"
        )
    results: dict[str, dict[str, dict[str, Any]]] = {}
    runs: dict[str, tuple[TourRun, gpd.GeoDataFrame, str]] = {}
    failed: dict[str, str] = {}
    for name, tour_dir in names.items():
        try:
            store = TourStore(tour_dir, outs[name], force=force)
            cfg = _tour_config(tour_dir, base)
            results[name], runs[name] = _process_tour(name, store, cfg, model, runner, progress)
        except GeosignsError as exc:
            if isinstance(exc, ClusterError) or exc is model.error:
                raise  # the whole run's problem: every other tour would fail the same way
            if len(names) == 1:
                raise _naming_tour(exc, name) from exc
            failed[name] = str(exc)
            log.warning("tour %s skipped: %s", name, exc)
    if not runs:
        raise ToursFailedError(failed)
    if len(names) == 1:
        outputs = {n: out_dir / n for n in (*ARTIFACTS["localize"], *ARTIFACTS["export"])}
        return ProcessResult(out_dir, results, None, outputs)
    fuse_store = TourStore(names[next(iter(runs))], out_dir, force=force)
    fused = _fuse_tours(fuse_store, runs, base, model, sorted(failed))
    outputs = {n: out_dir / n for n in ARTIFACTS["fuse"]}
    return ProcessResult(out_dir, results, fused, outputs, failed)


def _naming_tour(exc: GeosignsError, name: str) -> GeosignsError:
    """The same error, its message starting with the tour's name (a batch's log names every tour)."""
    message = f"tour {name}: {exc}"
    try:
        return type(exc)(message)
    except TypeError:  # a subclass with another constructor
        return GeosignsError(message)


# --- one tour --------------------------------------------------------------------------------------


def _process_tour(
    name: str, store: TourStore, cfg: Config, model: _LazyModel, runner: DetectRunner, progress: bool
) -> tuple[dict[str, dict[str, Any]], tuple[TourRun, gpd.GeoDataFrame, str]]:
    import geosigns.filter as filter_stage
    import geosigns.ingest as ingest_stage
    import geosigns.localize as localize_stage

    reports: dict[str, dict[str, Any]] = {}

    started = time.perf_counter()
    tour: Tour = ingest_stage.load_tour(store.tour_dir)
    fp = _fingerprint("ingest", _tour_files(store.tour_dir, store.out_dir), _tour_tables(store.tour_dir))
    todo = _plan(store, "ingest", fp, reports)
    if todo:
        _write_csv(store, FRAMES_NAME, tour.frames)
        todo.report(
            started,
            n_frames=len(tour.frames),
            frames=len(tour.frames),
            gps_fixes=len(tour.gps),
            accelerometer_samples=0 if tour.accelerometer is None else len(tour.accelerometer),
            camera_source=tour.camera.source,
            hfov_deg=tour.camera.hfov_deg,
            tour_source=tour.source,
            problems=list(tour.problems),
        )

    started = time.perf_counter()
    fp = _fingerprint("filter", fp, dataclasses.asdict(cfg.filter))
    todo = _plan(store, "filter", fp, reports)
    if todo:
        decisions = filter_stage.filter_frames(tour, cfg.filter)
        _write_csv(store, FILTER_NAME, decisions)
        todo.report(
            started, n_frames=len(decisions), frames=len(decisions), kept=int(decisions["keep"].sum())
        )
    else:
        decisions = _read_filter(store)

    started = time.perf_counter()
    fp = _fingerprint("detect", fp, dataclasses.asdict(cfg.detect), model.identity)
    todo = _plan(store, "detect", fp, reports)
    if todo:
        kept = decisions.loc[decisions["keep"].astype(bool), "file"].astype(str).tolist()
        detected = _detect(store, fp, kept, model, cfg, runner, progress)
        detections = detected.boxes
        _write_csv(store, DETECTIONS_NAME, detections)
        _drop_cache(_cache_path(store, fp))
        todo.report(
            started,
            n_frames=len(kept) - detected.n_cached,
            frames=len(kept),
            frames_from_cache=detected.n_cached,
            unreadable_frames=detected.unreadable,
            frames_with_detections=int(detections["file"].nunique()),
            detections=len(detections),
            per_class=detections["class"].value_counts().to_dict(),
            workers=runner.workers,
            scheduler=runner.scheduler,
            devices=detected.devices,
        )
    else:
        detections = _read_detections(store)

    started = time.perf_counter()
    fp = _fingerprint("localize", fp, dataclasses.asdict(cfg.localize))
    todo = _plan(store, "localize", fp, reports)
    if todo:
        observations, signs = localize_stage.localize(tour, detections, model.catalogue, cfg.localize)
        write_geojson(observations, store.output(OBSERVATIONS_NAME))
        write_geojson(signs, store.output(SIGNS_NAME))
        todo.report(
            started,
            n_frames=len(tour.frames),
            detections=len(detections),
            observations=len(observations),
            signs=len(signs),
        )
    else:
        observations = read_geojson(store.output(OBSERVATIONS_NAME))
        signs = read_geojson(store.output(SIGNS_NAME))

    run = TourRun(tour=tour, decisions=decisions, detections=detections)
    started = time.perf_counter()
    localize_fp = fp
    fp = _fingerprint("export", fp)
    todo = _plan(store, "export", fp, reports)
    if todo:
        written = write_outputs(store.out_dir, {name: run}, signs, observations, model.catalogue)
        todo.report(
            started,
            n_frames=len(tour.frames),
            signs=len(signs),
            files=sorted(p.name for p in written.values()),
        )
    return reports, (run, observations, localize_fp)


class _Todo:
    """A stage that has to run; ``report`` records its counts and input fingerprint when it is done."""

    def __init__(self, store: TourStore, stage: str, fingerprint: str, reports: dict[str, dict[str, Any]]):
        self.store, self.stage, self.fingerprint, self.reports = store, stage, fingerprint, reports

    def report(self, started_s: float, n_frames: int | None = None, **counts: Any) -> None:
        """``n_frames``: the frames the stage handled, for its throughput ``frames_per_s``."""
        elapsed_s = time.perf_counter() - started_s  # one clock reading for wall_s and frames_per_s
        if n_frames is not None:
            counts["frames_per_s"] = round(n_frames / elapsed_s, 2) if n_frames and elapsed_s > 0 else None
        self.store.write_report(
            self.stage, started_s, elapsed_s=elapsed_s, **counts, inputs=self.fingerprint, finished=True
        )
        report = self.store.read_json(f"reports/{self.stage}.json")  # plain JSON types, as on a rerun
        self.reports[self.stage] = {**report, "reused": False}
        log.info("%s: %s", self.stage, {k: v for k, v in report.items() if k not in ("stage", "inputs")})


def _plan(store: TourStore, stage: str, fingerprint: str, reports: dict[str, dict[str, Any]]) -> _Todo | None:
    """None when the stage's artifacts can be reused; raises rather than overwrite other inputs' results.

    Before a stage runs, its report is written with ``finished: false``: a later run on the same
    inputs then knows the artifacts are its own leftovers and redoes the stage without ``--force``.
    A fusion that left out failed tours is meant to be replaced once they are fixed, so it is too.
    """
    artifacts = ARTIFACTS[stage]
    present = [n for n in artifacts if store.output(n).exists()]
    previous = _previous_report(store, stage)
    same_inputs = previous is not None and previous.get("inputs") == fingerprint
    if previous is not None and previous.get("failed_tours") and previous.get("inputs") != fingerprint:
        present = []  # our own partial fusion: replace it
    if present and not store.force:
        if (
            same_inputs
            and previous is not None
            and previous.get("finished")
            and len(present) == len(artifacts)
        ):
            reports[stage] = {**previous, "reused": True}
            log.info("%s: reusing %s (inputs unchanged)", stage, ", ".join(artifacts))
            return None
        if not same_inputs:
            raise OutputExistsError(
                f"{store.output(present[0])} was made from other inputs (stage {stage}); "
                "pass --force to redo every stage, or choose another output folder"
            )
    store.write_json(f"reports/{stage}.json", {"stage": stage, "inputs": fingerprint, "finished": False})
    return _Todo(store, stage, fingerprint, reports)


def _previous_report(store: TourStore, stage: str) -> dict[str, Any] | None:
    try:
        report = store.read_json(f"reports/{stage}.json")
    except (OSError, ValueError):
        return None
    return report if isinstance(report, dict) else None


# --- detection with a per-frame cache --------------------------------------------------------------


@dataclass(frozen=True)
class _Detected:
    boxes: pd.DataFrame  # DETECTION_COLUMNS, in the order of the frames asked for
    n_cached: int  # frames taken from an interrupted run's cache
    unreadable: list[str]  # frames that did not decode (a warning names each)
    devices: list[str]  # where the network ran in this run


def _detect(
    store: TourStore,
    fingerprint: str,
    files: list[str],
    model: _LazyModel,
    cfg: Config,
    runner: DetectRunner,
    progress: bool,
) -> _Detected:
    """Detect on ``files``, appending each finished chunk to the cache and skipping frames already in it.

    Only this process writes the cache, one chunk per result and each frame keyed by name, so chunks
    finishing in any order (or a chunk dask redid after a worker died) give each frame exactly once.
    """
    from tqdm import tqdm

    cache = _cache_path(store, fingerprint)
    for stale in cache.parent.glob("detections-*.jsonl") if cache.parent.is_dir() else ():
        if stale != cache:
            stale.unlink()  # made with other inputs: useless for this run
    if store.force:
        cache.unlink(missing_ok=True)
    done = _read_cache(cache)
    todo = [f for f in files if f not in done]
    n_cached = len(files) - len(todo)
    if n_cached:
        log.info("detect: %d of %d frames from the cache of an earlier run", n_cached, len(files))
    chunks = [todo[i : i + DETECT_CHUNK_FRAMES] for i in range(0, len(todo), DETECT_CHUNK_FRAMES)]
    if chunks:
        model.model  # noqa: B018 - a missing or broken model fails here, before any worker starts
    cache.parent.mkdir(parents=True, exist_ok=True)
    bar = tqdm(
        total=len(files), initial=n_cached, unit="frame", desc="detect", disable=None if progress else True
    )
    devices: set[str] = set()
    with cache.open("a", encoding="utf-8") as fh, bar:
        for chunk, result in runner.run(store.images_dir, chunks, cfg.detect):
            unreadable = set(result.unreadable)
            for name in sorted(unreadable):  # as detect_images words it
                log.warning(
                    "skipping cannot read image %s: missing or not a JPEG/PNG/PPM file",
                    store.images_dir / name,
                )
            columns = list(DETECTION_COLUMNS[1:])
            by_file = {f: b[columns].to_numpy().tolist() for f, b in result.boxes.groupby("file", sort=False)}
            lines = []
            for file in chunk:
                if file in done:
                    continue  # recorded already: never twice
                done[file] = {"file": file, "boxes": by_file.get(file, []), "unreadable": file in unreadable}
                lines.append(json.dumps(done[file]) + "\n")
            fh.write("".join(lines))
            fh.flush()
            devices.add(result.device)
            bar.update(len(lines))
    rows = [[file, *box] for file in files for box in done[file]["boxes"]]
    table = pd.DataFrame(rows, columns=list(DETECTION_COLUMNS)).astype(
        {"file": str, "class": str, "score": float, "x1": float, "y1": float, "x2": float, "y2": float}
    )
    return _Detected(table, n_cached, [f for f in files if done[f]["unreadable"]], sorted(devices))


def _cache_path(store: TourStore, fingerprint: str) -> Path:
    return store.output(f"cache/detections-{fingerprint}.jsonl")


def _drop_cache(path: Path) -> None:
    path.unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        path.parent.rmdir()  # only when empty


def _read_cache(path: Path) -> dict[str, dict[str, Any]]:
    """Frames already detected; a line cut off by an interrupt is ignored (that frame is redone)."""
    done: dict[str, dict[str, Any]] = {}
    if not path.exists():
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


# --- several tours ---------------------------------------------------------------------------------


def _fuse_tours(
    store: TourStore,
    runs: dict[str, tuple[TourRun, gpd.GeoDataFrame, str]],
    config: Config,
    model: _LazyModel,
    failed: list[str],
) -> dict[str, Any]:
    """Fuse the observations of all tours again: sightings of one sign from several rides.

    ``failed``: tours left out; the fusion is then replaced without ``--force`` once they are fixed."""
    import geopandas as gpd

    from geosigns.localize.fuse import fuse

    started = time.perf_counter()
    fp = _fingerprint("fuse", sorted(fp for _, _, fp in runs.values()), dataclasses.asdict(config.localize))
    reports: dict[str, dict[str, Any]] = {}
    todo = _plan(store, "fuse", fp, reports)
    if todo:
        every = gpd.GeoDataFrame(
            pd.concat([obs.assign(tour=name) for name, (_, obs, _) in runs.items()], ignore_index=True),
            crs=CRS,
        )
        observations, signs = fuse(
            every.drop(columns=["sign_id"], errors="ignore"), model.catalogue, config.localize
        )
        write_geojson(observations, store.output(OBSERVATIONS_NAME))
        write_geojson(signs, store.output(SIGNS_NAME))
        tours = {name: run for name, (run, _, _) in runs.items()}
        write_outputs(store.out_dir, tours, signs, observations, model.catalogue, recording=False)
        todo.report(
            started, tours=len(runs), observations=len(observations), signs=len(signs), failed_tours=failed
        )
    return reports["fuse"]


# --- helpers ---------------------------------------------------------------------------------------


class _LazyModel:
    """The detector, loaded on first use: a fully resumed run never pays for loading it."""

    def __init__(self, path: Path | None, device: str = "auto") -> None:
        self.path = None if path is None else Path(path)
        self.device = device
        self._model: DetectorModel | None = None
        self.error: GeosignsError | None = None  # why it did not load: the whole run's problem

    @property
    def model(self) -> DetectorModel:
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
    def identity(self) -> list[Any]:
        """What the detections depend on: the model file(s) by name, size and mtime."""
        from geosigns.detect.model import default_model_path

        path = default_model_path() if self.path is None else self.path
        if path.is_dir():
            return _tour_files(path, None)
        return [_stat(path, path.parent)] if path.exists() else [str(path)]


def _tour_names(tour_dirs: list[Path]) -> dict[str, Path]:
    names: dict[str, Path] = {}
    for tour_dir in tour_dirs:
        base = tour_dir.resolve().name or "tour"
        name, i = base, 2
        while name in names:
            name, i = f"{base}-{i}", i + 1
        names[name] = tour_dir
    return names


def _tour_config(tour_dir: Path, base: Config) -> Config:
    """The tour's own ``tour.toml`` [filter]/[detect]/[localize] tables override ``base``."""
    from geosigns.ingest.canonical import read_tour_toml

    return base.overlay(read_tour_toml(tour_dir), source=str(tour_dir / "tour.toml"))


def _tour_tables(tour_dir: Path) -> dict[str, Any]:
    """tour.toml without the stage tables: those are part of the later stages' fingerprints."""
    from geosigns.ingest.canonical import read_tour_toml

    stages = {f.name for f in dataclasses.fields(Config)}
    return {k: v for k, v in read_tour_toml(tour_dir).items() if k not in stages}


def _tour_files(root: Path, skip: Path | None) -> list[list[Any]]:
    """(name, size, mtime) of every input file: enough to notice an added, removed or edited file.

    The tour's tour.toml is left out; :func:`_tour_tables` fingerprints what in it matters to ingest.
    """
    skip_resolved = skip.resolve() if skip is not None else None
    entries = []
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        dirnames[:] = sorted(
            d for d in dirnames if not d.startswith(".") and (here / d).resolve() != skip_resolved
        )
        entries += [
            _stat(here / f, root)
            for f in sorted(filenames)
            if not f.startswith(".") and (here / f) != root / "tour.toml"
        ]
    return entries


def _stat(path: Path, root: Path) -> list[Any]:
    st = path.stat()
    return [path.relative_to(root).as_posix(), st.st_size, st.st_mtime_ns]


def _fingerprint(*parts: Any) -> str:
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _write_csv(store: TourStore, name: str, table: pd.DataFrame) -> None:
    with store.atomic_path(name) as tmp:
        table.to_csv(tmp, index=False)


def _read_filter(store: TourStore) -> pd.DataFrame:
    table = pd.read_csv(store.output(FILTER_NAME), dtype={"file": str, "reasons": str}, keep_default_na=False)
    return table.assign(keep=table["keep"].astype(str).str.lower().eq("true"))


def _read_detections(store: TourStore) -> pd.DataFrame:
    return pd.read_csv(store.output(DETECTIONS_NAME), dtype={"file": str, "class": str})
