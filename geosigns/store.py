"""TourStore: the tour folder (input) and the run's output folder, artifact by artifact.

Modelled on OpenSfM's DataSet: every stage reads and writes its artifacts through this class, so the
layout lives in one place. Writes are atomic (temp file + rename) so an interrupted run never leaves
a half-written artifact; a stage whose artifact exists is skipped unless ``force``.

Output layout (``OUT``)::

    OUT/frames.csv            ingest: every frame with time, position, speed, heading, accuracy
    OUT/filter.csv            filter: frames with keep + reasons
    OUT/detections.csv        detect: file,class,score,x1,y1,x2,y2
    OUT/observations.geojson  localize: one point per single-view estimate
    OUT/signs.geojson         localize: fused signs
    OUT/signs.gpkg, OUT/signs.osm, OUT/tour.rrd   export
    OUT/reports/<stage>.json  counts and wall time per stage
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Any

from geosigns.atomic import atomic_path
from geosigns.errors import OutputExistsError, TourFormatError


class TourStore:
    def __init__(self, tour_dir: Path, out_dir: Path | None = None, force: bool = False) -> None:
        self.tour_dir = Path(tour_dir)
        if not self.tour_dir.is_dir():
            raise TourFormatError(
                f"tour folder {self.tour_dir} does not exist; pass the folder that holds images/ and gps.csv"
            )
        self.out_dir = Path(out_dir) if out_dir is not None else self.tour_dir / "geosigns-out"
        self.force = force

    # --- inputs -----------------------------------------------------------------------------------
    def input(self, name: str) -> Path:
        return self.tour_dir / name

    @property
    def images_dir(self) -> Path:
        return self.tour_dir / "images"

    # --- outputs ----------------------------------------------------------------------------------
    def output(self, name: str) -> Path:
        return self.out_dir / name

    def has(self, name: str) -> bool:
        """True when the artifact exists and may be reused (i.e. not forced)."""
        return not self.force and self.output(name).exists()

    def check_writable(self, name: str) -> Path:
        """Refuse to overwrite silently: an existing output needs ``force``."""
        path = self.output(name)
        if path.exists() and not self.force:
            raise OutputExistsError(f"{path} exists; pass --force to overwrite it")
        return path

    def atomic_path(self, name: str) -> contextlib.AbstractContextManager[Path]:
        """A temporary path next to the artifact; it replaces the artifact only on success."""
        return atomic_path(self.output(name))

    def write_text(self, name: str, text: str) -> Path:
        with self.atomic_path(name) as tmp:
            tmp.write_text(text, encoding="utf-8")
        return self.output(name)

    def write_json(self, name: str, obj: Any) -> Path:
        return self.write_text(name, json.dumps(obj, indent=2, sort_keys=False, default=str) + "\n")

    def read_json(self, name: str) -> Any:
        return json.loads(self.output(name).read_text(encoding="utf-8"))

    def write_report(
        self, stage: str, started_s: float, elapsed_s: float | None = None, **counts: Any
    ) -> dict[str, Any]:
        """The small per-stage JSON report: counts plus wall time (``elapsed_s`` if the caller timed it)."""
        if elapsed_s is None:
            elapsed_s = time.perf_counter() - started_s
        report = {"stage": stage, **counts, "wall_s": round(elapsed_s, 3)}
        self.write_json(f"reports/{stage}.json", report)
        return report
