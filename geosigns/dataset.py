"""TourDataset: a tour folder (the inputs) and its output folder (the artifacts), artifact by artifact.

Modelled on OpenSfM's DataSet: every stage reads and writes its artifacts through this object, which is
the one place that knows their names and formats (typed ``load_*``/``save_*``), fingerprints a stage's
inputs and decides, from the stage's previous report, whether to reuse, redo or refuse (:meth:`plan`).
Writes are atomic (temp file + rename): an interrupted run never leaves a half-written artifact.

Output layout (``OUT``)::

    OUT/frames.csv            ingest: every frame with time, position, speed, heading, accuracy
    OUT/filter.csv            filter: frames with keep + reasons
    OUT/detections.csv        detect: file,class,score,x1,y1,x2,y2 (cache/ while running)
    OUT/observations.geojson  localize: one point per single-view estimate
    OUT/signs.geojson         localize: fused signs
    OUT/signs.gpkg, OUT/signs.osm, OUT/tour.rrd   export (geosigns.export.FORMATS)
    OUT/reports/<stage>.json  counts, wall time, the input fingerprint, finished

A dataset without an output folder (``out_dir=None``) keeps everything in memory: ``geosigns filter``
without ``-o`` runs the same stages and writes nothing.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import geosigns
from geosigns.atomic import atomic_path
from geosigns.errors import OutputExistsError, TourFormatError, UsageError

if TYPE_CHECKING:
    import geopandas as gpd
    import pandas as pd

log = logging.getLogger(__name__)

IMAGES_DIR = "images"
TOUR_TOML = "tour.toml"
FRAMES = "frames.csv"
FILTER = "filter.csv"
DETECTIONS = "detections.csv"
OBSERVATIONS = "observations.geojson"
SIGNS = "signs.geojson"
REPORTS_DIR = "reports"
CACHE_DIR = "cache"


def fingerprint(*parts: Any) -> str:
    """A short hash of a stage's inputs; the geosigns version is always one of them, so an upgrade
    redoes the stages instead of reusing what older code made."""
    text = json.dumps([geosigns.__version__, *parts], sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def file_hash(path: Path) -> str:
    """SHA-256 of a file's content (a model file: renaming or touching it does not change it)."""
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def printable_name(name: str | Path) -> str:
    """A file name as text: bytes that are not UTF-8 (another system's encoding, which Python keeps as
    surrogates) as ``\\xff`` escapes. Such a name is not UTF-8 when this differs from it."""
    return os.fsencode(str(name)).decode("utf-8", "backslashreplace")


def folder_files(root: Path, skip: Iterable[Path] = ()) -> list[list[Any]]:
    """(name, size, mtime) of every file under ``root``: enough to notice an added, removed or edited
    file. Hidden files, ``skip`` folders and the tour's tour.toml (whose stage tables belong to the
    later stages' fingerprints) are left out. Linked folders are followed (a tour's images/ kept on
    other storage), each real folder once. Ingest reads its frames from this same listing."""
    skipped = {p.resolve() for p in skip}
    seen: set[Path] = set()
    entries = []
    for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
        here = Path(dirpath)
        seen.add(here.resolve())
        dirnames[:] = sorted(
            d
            for d in dirnames
            if not d.startswith(".") and (here / d).resolve() not in skipped | seen  # a link loop
        )
        for name in sorted(filenames):
            if not name.startswith(".") and (here / name) != root / TOUR_TOML:
                try:
                    st = (here / name).stat()
                    size, mtime = st.st_size, st.st_mtime_ns
                except OSError:  # a link to nothing: listed (ingest reports the frame unreadable)
                    size, mtime = -1, 0
                entries.append([(here / name).relative_to(root).as_posix(), size, mtime])
    return entries


@dataclass(frozen=True)
class Plan:
    """What to do with a stage: ``run`` it (its artifacts are missing, stale leftovers or forced), or
    reuse ``previous``, its report from the run that made the artifacts."""

    run: bool
    previous: dict[str, Any] | None = None


class TourDataset:
    def __init__(
        self, tour_dir: Path, out_dir: Path | None, force: bool = False, run_dir: Path | None = None
    ) -> None:
        """``run_dir``: the whole run's output folder, of which ``out_dir`` is one tour's part (several
        tours); like ``out_dir``, never one of the tour's inputs when it lies inside the tour."""
        self.tour_dir = Path(tour_dir)
        if not self.tour_dir.is_dir():
            raise TourFormatError(
                f"tour folder {self.tour_dir} does not exist; pass the folder that holds images/ and gps.csv"
            )
        self.out_dir = None if out_dir is None else Path(out_dir)
        if self.out_dir is not None and self.out_dir.resolve() == self.tour_dir.resolve():
            raise UsageError(
                f"output folder {self.out_dir} is the tour folder: its frames.csv would be overwritten; "
                "choose another -o folder"
            )
        self.force = force
        self.run_dir = run_dir

    @property
    def persistent(self) -> bool:
        return self.out_dir is not None

    # --- inputs -----------------------------------------------------------------------------------
    @property
    def images_dir(self) -> Path:
        return self.tour_dir / IMAGES_DIR

    def input_files(self) -> list[list[Any]]:
        """The tour's files by name, size and mtime (the output folders left out when they are inside)."""
        return folder_files(self.tour_dir, [d for d in (self.out_dir, self.run_dir) if d is not None])

    # --- outputs ----------------------------------------------------------------------------------
    def path(self, name: str) -> Path:
        if self.out_dir is None:
            raise RuntimeError("this dataset has no output folder")  # a bug, not a user error
        return self.out_dir / name

    def exists(self, name: str) -> bool:
        return self.out_dir is not None and self.path(name).exists()

    def atomic_path(self, name: str) -> contextlib.AbstractContextManager[Path]:
        """A temporary path next to the artifact; it replaces the artifact only on success."""
        return atomic_path(self.path(name))

    def write_text(self, name: str, text: str) -> Path:
        with self.atomic_path(name) as tmp:
            tmp.write_text(text, encoding="utf-8")
        return self.path(name)

    def write_json(self, name: str, obj: Any) -> Path:
        return self.write_text(name, json.dumps(obj, indent=2, default=str) + "\n")

    def read_json(self, name: str) -> Any:
        return json.loads(self.path(name).read_text(encoding="utf-8"))

    # --- typed artifacts --------------------------------------------------------------------------
    def save_frames(self, frames: pd.DataFrame) -> None:
        self._save_csv(FRAMES, frames)

    def save_filter(self, decisions: pd.DataFrame) -> None:
        self._save_csv(FILTER, decisions)

    def load_filter(self) -> pd.DataFrame:
        import pandas as pd

        table = pd.read_csv(self.path(FILTER), dtype={"file": str, "reasons": str}, keep_default_na=False)
        return table.assign(keep=table["keep"].astype(str).str.lower().eq("true"))

    def save_detections(self, detections: pd.DataFrame) -> None:
        self._save_csv(DETECTIONS, detections)

    def load_detections(self) -> pd.DataFrame:
        import pandas as pd

        return pd.read_csv(self.path(DETECTIONS), dtype={"file": str, "class": str})

    def detection_cache(self, stage_fingerprint: str) -> Path:
        """Per-frame JSON lines of an unfinished detection run with these inputs."""
        return self.path(f"{CACHE_DIR}/detections-{stage_fingerprint}.jsonl")

    def other_detection_caches(self, stage_fingerprint: str) -> list[Path]:
        """The caches of unfinished detection runs with other inputs."""
        mine = self.detection_cache(stage_fingerprint)
        folder = mine.parent
        return sorted(p for p in folder.glob("detections-*.jsonl") if p != mine) if folder.is_dir() else []

    def save_observations(self, observations: gpd.GeoDataFrame) -> None:
        self._save_geojson(OBSERVATIONS, observations)

    def load_observations(self) -> gpd.GeoDataFrame:
        return self._load_geojson(OBSERVATIONS)

    def save_signs(self, signs: gpd.GeoDataFrame) -> None:
        self._save_geojson(SIGNS, signs)

    def load_signs(self) -> gpd.GeoDataFrame:
        return self._load_geojson(SIGNS)

    def _save_csv(self, name: str, table: pd.DataFrame) -> None:
        if self.persistent:
            with self.atomic_path(name) as tmp:
                table.to_csv(tmp, index=False)

    def _save_geojson(self, name: str, gdf: gpd.GeoDataFrame) -> None:
        from geosigns.export.geojson import write_geojson

        if self.persistent:
            write_geojson(gdf, self.path(name))

    def _load_geojson(self, name: str) -> gpd.GeoDataFrame:
        from geosigns.export.geojson import read_geojson

        return read_geojson(self.path(name))

    # --- reports and the skip / resume / refuse plan ----------------------------------------------
    def report(self, stage: str) -> dict[str, Any] | None:
        """The stage's last report, or None (never run, unreadable, or no output folder)."""
        if not self.exists(f"{REPORTS_DIR}/{stage}.json"):
            return None
        try:
            report = self.read_json(f"{REPORTS_DIR}/{stage}.json")
        except (OSError, ValueError):
            return None
        return report if isinstance(report, dict) else None

    def write_report(self, stage: str, report: dict[str, Any]) -> dict[str, Any]:
        """Write the stage's report; returns it as JSON reads it back (plain types, as on a rerun)."""
        report = {"stage": stage, **report}
        if not self.persistent:
            return json.loads(json.dumps(report, default=str))
        self.write_json(f"{REPORTS_DIR}/{stage}.json", report)
        return self.read_json(f"{REPORTS_DIR}/{stage}.json")

    def plan(
        self,
        stage: str,
        stage_fingerprint: str,
        artifacts: tuple[str, ...],
        replaces: Callable[[dict[str, Any]], bool] | None = None,
    ) -> Plan:
        """Reuse the artifacts when they were made from the same inputs by a finished run; redo them
        when they are leftovers of an interrupted run on the same inputs (or ``force``); otherwise
        raise rather than overwrite another run's results.

        Before a stage runs, its report is written with ``finished: false``, which is how a later run
        knows the artifacts are its own leftovers. ``replaces(previous report)``: whether this run may
        replace artifacts of other inputs all the same (a fusion that left out failed tours, rerun on
        the same tours once they are fixed).
        """
        previous = self.check(stage, stage_fingerprint, artifacts, replaces)
        if previous is not None:
            log.info("%s: reusing %s (inputs unchanged)", stage, ", ".join(artifacts))
            return Plan(run=False, previous=previous)
        if self.persistent:
            self.write_json(
                f"{REPORTS_DIR}/{stage}.json",
                {"stage": stage, "inputs": stage_fingerprint, "finished": False},
            )
        return Plan(run=True)

    def check(
        self,
        stage: str,
        stage_fingerprint: str,
        artifacts: tuple[str, ...],
        replaces: Callable[[dict[str, Any]], bool] | None = None,
    ) -> dict[str, Any] | None:
        """:meth:`plan`'s decision without writing anything: the previous report where the artifacts
        are reused, None where the stage would run; raises where it would refuse. A run checks every
        stage before the first writes (a refusal at the last stage must not follow new artifacts of
        the first)."""
        if not self.persistent:
            return None
        present = [n for n in artifacts if self.path(n).exists()]
        previous = self.report(stage)
        same_inputs = previous is not None and previous.get("inputs") == stage_fingerprint
        if previous is not None and not same_inputs and replaces is not None and replaces(previous):
            present = []  # our own partial result: replace it
        if not present or self.force:
            return None
        if (
            same_inputs
            and previous is not None
            and previous.get("finished")
            and len(present) == len(artifacts)
        ):
            return previous
        if not same_inputs:
            made = (
                "was made from other inputs"
                if previous is not None
                else f"exists, but no reports/{stage}.json says geosigns made it"
            )
            raise OutputExistsError(
                f"{self.path(present[0])} {made} (stage {stage}); "
                "pass --force to redo every stage, or choose another output folder"
            )
        return None
