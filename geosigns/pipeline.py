"""``process``: every tour through the stage table (geosigns/stages.py), then the tours fused again.

ingest → filter → detect (kept frames only) → localize → export, each persisted through a
TourDataset so a run can be resumed. Each stage records a fingerprint of its inputs (the tour's
files, its config section, the model file's hash, the geosigns version, the upstream stage's
fingerprint) in ``OUT/reports/<stage>.json``. On a rerun without ``force``:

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

import dataclasses
import logging
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from geosigns.cluster import ClusterError, DetectRunner
from geosigns.config import Config, LocalizeConfig
from geosigns.dataset import OBSERVATIONS, SIGNS, TourDataset, fingerprint
from geosigns.errors import GeosignsError, UsageError
from geosigns.export import FORMATS, write_outputs
from geosigns.ingest import load_tour_config
from geosigns.records import CRS
from geosigns.stages import (
    FILTER_ONLY,
    LOCALIZE_CSV,
    PROCESS,
    ModelSource,
    TourState,
    run_stages,
)

log = logging.getLogger(__name__)

TOUR_OUTPUTS = (OBSERVATIONS, SIGNS, *(f.file for f in FORMATS))
FUSED_OUTPUTS = (OBSERVATIONS, SIGNS, *(f.file for f in FORMATS if f.fused))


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
                if stage == "filter" and "mode" in report:  # adaptive (speed_drop+bump), kept 72 of 359
                    counts = (
                        f"{report['mode']} ({report['cues']}), kept {report['kept']} of {report['frames']}"
                    )
                how = "reused" if report.get("reused") else f"{report.get('wall_s', 0):.1f} s"
                if not report.get("reused") and report.get("frames_per_s") is not None:
                    how += f", {report['frames_per_s']:g} frames/s"
                lines.append(f"  {stage:<9} {counts} ({how})")
                lines += _problem_lines(report.get("problems") or [])
        for name, message in self.failed.items():
            lines.append(f"{name}: skipped: {message}")
        if self.fused is not None:
            n_obs, n_signs = self.fused.get("observations"), self.fused.get("signs")
            n_tours, n_given = self.fused.get("tours"), len(self.tours) + len(self.failed)
            several = self.fused.get("signs_of_several_passes")
            lines.append(
                f"{n_tours} of {n_given} tours: {n_obs} observations fused into {n_signs} "
                + ("sign" if n_signs == 1 else "signs")
                + (f", {several} of them seen on several passes" if several is not None else "")
            )
            pairs, factor = self.fused.get("repeat_pass_pairs", 0), self.fused.get("accuracy_factor", 1.0)
            if pairs and factor != 1.0:  # the phone's accuracy measured where tours passed one sign
                lines.append(
                    f"  accuracy_m × {factor:g}: the GPS accuracy {pairs} pairs of repeat passes measured"
                )
        lines.append(f"results in {self.out_dir}: " + ", ".join(sorted(self.outputs)))
        return "\n".join(lines)


MAX_PROBLEM_LINES = 5


def _problem_lines(problems: list[str]) -> list[str]:
    """What ingest repaired or left out (frames outside the GPS time, dropped fixes), so a rider sees it
    without opening the report; the whole list is in reports/ingest.json and ``geosigns inspect``."""
    if not problems:
        return []
    lines = [f"  {'problems':<9} {len(problems)} (reports/ingest.json)"]
    lines += [f"    - {p}" for p in problems[:MAX_PROBLEM_LINES]]
    if len(problems) > MAX_PROBLEM_LINES:
        lines.append(f"    ... and {len(problems) - MAX_PROBLEM_LINES} more")
    return lines


def _plain(value: Any) -> str:
    return ", ".join(map(str, value)) if isinstance(value, list) else str(value)


_SUMMARY_KEYS = {
    "ingest": ("frames", "gps_fixes"),
    "filter": ("frames", "kept"),
    "detect": ("frames", "detections", "frames_from_cache"),
    "localize": (
        "observations",
        "signs",
        "signs_seen_once",
        "signs_merged_from_several_classes",
        "signs_of_another_size_class",
        "signs_at_implausible_height",
    ),
    "export": ("files",),
}


def process(
    tour_dirs: Sequence[Path],
    out_dir: Path,
    *,
    model_path: Path | None = None,
    force: bool = False,
    workers: int = 0,
    scheduler: str | None = None,
    device: str = "auto",
    progress: bool = False,
    overrides: dict[str, dict[str, Any]] | None = None,
) -> ProcessResult:
    """Run every stage on each tour. Detection runs in this process, or with ``workers`` > 0 on a local
    dask cluster of that many processes, or on the dask scheduler at ``scheduler`` (``tcp://host:port``);
    ``device`` (auto, cpu, cuda) is where the network runs, on the workers too. ``overrides``: stage
    settings (``{"filter": {"mode": "all"}}``, the command line's) over each tour's tour.toml.

    Returns the per-stage reports. A tour that fails is skipped and named in ``failed`` when other tours
    succeed; a single tour's error, or every tour failing (ToursFailedError), raises. Errors are
    GeosignsError subclasses with a one-line message (OSError: "cannot read or write"), except a bug
    hit by a single tour, which propagates as it is (the CLI names it one).
    """
    if not tour_dirs:
        raise UsageError("no tour given; pass at least one TOUR_DIR")
    if workers < 0:
        raise UsageError(f"--workers must be 0 (in-process) or more, not {workers}")
    if workers and scheduler:
        raise UsageError("--workers and --scheduler exclude each other; pass one of them")
    base = Config()  # each tour's tour.toml over the defaults, the command line's overrides over both
    out_dir = Path(out_dir)
    names = _tour_names([Path(t) for t in tour_dirs])
    if not scheduler:  # here or on local workers: a --device this machine lacks fails before any write
        from geosigns.detect.device import resolve_device

        resolve_device(device)
    # on a cluster the workers run the network on --device; here the model only has to load (to fail
    # early, and for its catalogue): on the CPU, leaving the GPU's memory to the workers
    model = ModelSource(model_path, "cpu" if workers or scheduler else device)
    runner = DetectRunner(
        lambda: model.model, model.file, workers=workers, scheduler=scheduler, device=device
    )
    try:
        with runner:
            return _process(names, out_dir, base, model, force, runner, progress, overrides or {})
    except OSError as exc:  # a full disk, a read-only or vanished folder: not a bug, say what failed
        where = exc.filename or out_dir
        raise GeosignsError(f"cannot read or write {where}: {exc.strerror or exc}") from exc


def _process(
    names: dict[str, Path],
    out_dir: Path,
    base: Config,
    model: ModelSource,
    force: bool,
    runner: DetectRunner,
    progress: bool,
    overrides: dict[str, dict[str, Any]],
) -> ProcessResult:
    outs = {name: out_dir if len(names) == 1 else out_dir / name for name in names}
    tours = {tour_dir.resolve() for tour_dir in names.values()}
    clash = [out for out in (out_dir, *outs.values()) if out.resolve() in tours]
    if clash:
        raise UsageError(
            f"output folder {clash[0]} is a tour folder: its frames.csv would be overwritten; "
            "choose another -o folder"
        )
    results: dict[str, dict[str, dict[str, Any]]] = {}
    states: dict[str, TourState] = {}
    failed: dict[str, str] = {}
    detect_rows, map_rows = PROCESS[:3], PROCESS[3:]
    # A tour's localize + export overlap the next tour's detection: one thread, so tours map in order.
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="geosigns-map") as mapper:
        mapping: dict[str, Future[dict[str, dict[str, Any]]]] = {}
        for name, tour_dir in names.items():
            try:
                dataset = TourDataset(tour_dir, outs[name], force=force, run_dir=out_dir)
                config = load_tour_config(tour_dir, base).overlay(overrides, source="command line")
                state = TourState(name, dataset, config, model=model, runner=runner, progress=progress)
                results[name] = run_stages(state, detect_rows, then=map_rows)
                states[name] = state
                mapping[name] = mapper.submit(run_stages, state, map_rows, detect_rows[-1].name)
            except Exception as exc:
                _tour_failed(exc, name, len(names), model, failed)
        for name, future in mapping.items():
            try:
                results[name].update(future.result())
            except Exception as exc:
                del states[name], results[name]
                _tour_failed(exc, name, len(names), model, failed)
    if not states:
        raise ToursFailedError(failed)
    if len(names) == 1:
        return ProcessResult(out_dir, results, None, {n: out_dir / n for n in TOUR_OUTPUTS})
    fuse_dataset = TourDataset(names[next(iter(states))], out_dir, force=force, run_dir=out_dir)
    fused = _fuse_tours(fuse_dataset, states, base, model, sorted(failed))
    outputs = {n: out_dir / n for n in FUSED_OUTPUTS}
    return ProcessResult(out_dir, results, fused, outputs, failed)


def _tour_failed(exc: Exception, name: str, n_tours: int, model: ModelSource, failed: dict[str, str]) -> None:
    """Record a tour's failure, or raise when it is the whole run's (or the only tour's) problem. A bug
    one ride's data hit is recorded as an internal error among several tours: the others go on."""
    if isinstance(exc, OSError) and n_tours > 1:  # one tour's folder: not a bug (one tour: process says so)
        exc = GeosignsError(f"cannot read or write {exc.filename or name}: {exc.strerror or exc}")
    if not isinstance(exc, GeosignsError):
        if n_tours == 1:
            raise exc
        exc = _internal_error(exc, name)
    if isinstance(exc, ClusterError) or exc is model.error:
        raise exc  # every other tour would fail the same way
    if n_tours == 1:
        raise _naming_tour(exc, name) from exc
    failed[name] = str(exc)
    log.warning("tour %s skipped: %s", name, exc)


def _internal_error(exc: Exception, name: str) -> GeosignsError:
    """An unexpected error of one tour, logged with its traceback, as a reportable one-line error."""
    log.debug("tour %s failed", name, exc_info=exc)
    return GeosignsError(
        f"internal error ({type(exc).__name__}: {exc}); a bug in geosigns: please report it with the "
        "output of `geosigns -v process` on this tour"
    )


def _naming_tour(exc: GeosignsError, name: str) -> GeosignsError:
    """The same error, its message starting with the tour's name (a batch's log names every tour)."""
    message = f"tour {name}: {exc}"
    try:
        return type(exc)(message)
    except TypeError:  # a subclass with another constructor
        return GeosignsError(message)


# --- several tours ---------------------------------------------------------------------------------


def _fuse_tours(
    dataset: TourDataset,
    states: dict[str, TourState],
    config: Config,
    model: ModelSource,
    failed: list[str],
) -> dict[str, Any]:
    """Fuse the observations of all tours again: sightings of one sign from several rides.

    ``failed``: tours left out; the fusion is then replaced without ``--force`` by a run of the same
    tours once they are fixed (not by one of other tours: that fusion is another run's result)."""
    import geopandas as gpd

    from geosigns.localize.fuse import fuse, fusion_counts

    started = time.perf_counter()
    joint = joint_localize_config(states, config.localize)
    stage_fp = fingerprint(
        "fuse",
        sorted((name, s.fingerprints["localize"]) for name, s in states.items()),  # names: in the outputs
        dataclasses.asdict(joint),
    )
    batch = set(states) | set(failed)

    def fixed_batch(previous: dict[str, Any]) -> bool:
        """A fusion that left failed tours out, of this batch's tours: replaced once they are fixed."""
        tours = previous.get("tour_names")
        failed_then = previous.get("failed_tours") or []
        return bool(failed_then) and isinstance(tours, list) and set(tours) | set(failed_then) <= batch

    plan = dataset.plan("fuse", stage_fp, FUSED_OUTPUTS, replaces=fixed_batch)
    if not plan.run:
        return {**(plan.previous or {}), "reused": True}
    every = gpd.GeoDataFrame(
        pd.concat([_tour_observations(name, s) for name, s in states.items()], ignore_index=True),
        crs=CRS,
    )
    observations, signs = fuse(
        every.drop(columns=["sign_id"], errors="ignore"), model.catalogue, joint, tours_named=True
    )
    dataset.save_observations(observations)
    dataset.save_signs(signs)
    runs = {name: s.tour_run() for name, s in states.items()}
    assert dataset.out_dir is not None  # a batch always writes
    write_outputs(dataset.out_dir, runs, signs, observations, model.catalogue, fused=True)
    report = {
        "tours": len(states),
        "tour_names": sorted(states),
        "observations": len(observations),
        "signs": len(signs),
        **fusion_counts(observations, signs),
        "failed_tours": failed,
        "wall_s": round(time.perf_counter() - started, 3),
        "inputs": stage_fp,
        "finished": True,
    }
    return {**dataset.write_report("fuse", report), "reused": False}


def joint_localize_config(states: dict[str, TourState], run: LocalizeConfig) -> LocalizeConfig:
    """The [localize] settings for fusing several tours: the tours' own (tour.toml over the run's) where
    they all agree; where they differ, the run's, with a warning naming the settings (one fusion
    cannot group some sightings by one gate and others by another)."""
    configs = [s.config.localize for s in states.values()]
    if all(c == configs[0] for c in configs):
        return configs[0]
    differ = [
        f.name
        for f in dataclasses.fields(LocalizeConfig)
        if any(getattr(c, f.name) != getattr(configs[0], f.name) for c in configs)
    ]
    log.warning(
        "the tours' [localize] settings differ in %s; the tours are fused with the run's settings "
        "(set them alike in each tour.toml)",
        ", ".join(differ),
    )
    return run


def _tour_observations(name: str, state: TourState) -> pd.DataFrame:
    """A tour's observations for the joint fusion; fixes without an accuracy get the tour's own default
    (a tour without observations, read back from its empty GeoJSON, has no columns to fill)."""
    observations = state.need(state.observations, "observations").assign(tour=name)
    if "gps_accuracy_m" not in observations:
        return observations
    default = state.config.localize.default_gps_accuracy_m
    return observations.assign(gps_accuracy_m=observations["gps_accuracy_m"].fillna(default))


# --- helpers ---------------------------------------------------------------------------------------


def _tour_names(tour_dirs: list[Path]) -> dict[str, Path]:
    """A name per tour (its folder's, numbered where two folders share one); one folder given twice
    is refused: fused with itself, one recording would count as two passes of every sign."""
    seen: dict[Path, Path] = {}
    names: dict[str, Path] = {}
    for tour_dir in tour_dirs:
        if tour_dir.resolve() in seen:
            raise UsageError(
                f"tour folder {tour_dir} is given twice (also as {seen[tour_dir.resolve()]}); "
                "give each ride once"
            )
        seen[tour_dir.resolve()] = tour_dir
        base = tour_dir.resolve().name or "tour"
        name, i = base, 2
        while name in names:
            name, i = f"{base}-{i}", i + 1
        names[name] = tour_dir
    return names


def filter_tour(
    tour_dir: Path,
    out_dir: Path | None = None,
    *,
    overrides: dict[str, Any] | None = None,
    force: bool = False,
) -> pd.DataFrame:
    """``geosigns filter``: ingest + filter; the frames with ``keep`` and ``reasons``.

    ``overrides``: [filter] settings over the tour's tour.toml. With ``out_dir`` the artifacts are
    written (and reused, or refused) exactly as ``process`` does, so a later ``process -o`` into the
    same folder reuses them; without it nothing is written.
    """
    config = load_tour_config(Path(tour_dir)).overlay({"filter": overrides or {}}, source="command line")
    state = TourState(Path(tour_dir).name, TourDataset(tour_dir, out_dir, force=force), config)
    run_stages(state, FILTER_ONLY)
    return state.need(state.decisions, "the filter's decisions")


def localize_tour(
    tour_dir: Path,
    detections_csv: Path,
    out_dir: Path,
    *,
    catalogue_path: Path | None = None,
    force: bool = False,
) -> dict[str, dict[str, Any]]:
    """``geosigns localize``: ingest + a detections CSV + localize into ``out_dir`` (frames.csv,
    detections.csv, observations.geojson, signs.geojson and the reports), resumable like ``process``."""
    from geosigns.catalogue import load_catalogue

    state = TourState(
        Path(tour_dir).name,
        TourDataset(tour_dir, out_dir, force=force),
        load_tour_config(Path(tour_dir)),
        detections_csv=Path(detections_csv),
        catalogue_override=load_catalogue(catalogue_path),
    )
    return run_stages(state, LOCALIZE_CSV)
