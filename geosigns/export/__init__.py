"""Writers, one per format: GeoJSON and GeoPackage layers, a JOSM file, a Rerun recording.

``write_outputs`` is the export stage: it writes every entry of :data:`FORMATS` for one tour (or, for
signs fused across tours, the entries with ``fused=True``). A new output format is one more entry.
Each file is written to a temp file and renamed into place, so a crash leaves either the old file or
the new one, never half of one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import geopandas as gpd
    import pandas as pd

    from geosigns.catalogue import Catalogue
    from geosigns.records import Tour


@dataclass(frozen=True)
class TourRun:
    """One tour's tables as the writers need them: the ingested tour, filter verdicts, boxes."""

    tour: Tour
    decisions: pd.DataFrame  # file, time_s, keep, reasons
    detections: pd.DataFrame  # DETECTION_COLUMNS


@dataclass(frozen=True)
class ExportInput:
    """Everything a writer may use: the tours (name → run), the fused signs and their observations."""

    runs: Mapping[str, TourRun]
    signs: gpd.GeoDataFrame
    observations: gpd.GeoDataFrame
    catalogue: Catalogue | None


@dataclass(frozen=True)
class Format:
    """One output file: ``write(data, path)`` writes it atomically; ``fused``: also written for the
    signs of several tours fused together (a recording is of one ride only)."""

    name: str
    file: str
    write: Callable[[ExportInput, Path], Path]
    fused: bool = True


def _write_gpkg(data: ExportInput, path: Path) -> Path:
    from geosigns.export.gpkg import write_gpkg
    from geosigns.export.layers import frames_layer, track_layer

    tours = {name: run.tour for name, run in data.runs.items()}
    layers = {
        "signs": data.signs,
        "observations": data.observations,
        "track": track_layer(tours),
        "frames": frames_layer(
            tours,
            {name: run.decisions for name, run in data.runs.items()},
            {name: run.detections for name, run in data.runs.items()},
        ),
    }
    return write_gpkg(path, layers)


def _write_osm(data: ExportInput, path: Path) -> Path:
    from geosigns.export.osm import write_osm

    return write_osm(data.signs, path, data.catalogue)


def _write_rrd(data: ExportInput, path: Path) -> Path:
    from geosigns.export.rerun import write_recording

    (name, run), *_ = data.runs.items()
    return write_recording(
        path,
        tour=run.tour,
        decisions=run.decisions,
        detections=run.detections,
        observations=data.observations,
        signs=data.signs,
        name=name,
    )


FORMATS = (
    Format("gpkg", "signs.gpkg", _write_gpkg),
    Format("osm", "signs.osm", _write_osm),
    Format("rrd", "tour.rrd", _write_rrd, fused=False),
)


def write_outputs(
    out_dir: Path,
    runs: Mapping[str, TourRun],
    signs: gpd.GeoDataFrame,
    observations: gpd.GeoDataFrame,
    catalogue: Catalogue | None = None,
    *,
    fused: bool | None = None,
) -> dict[str, Path]:
    """Write every format of :data:`FORMATS` into ``out_dir``; for signs fused from several tours
    (``fused``, by default when ``runs`` holds more than one) only the formats made for them."""
    data = ExportInput(runs, signs, observations, catalogue)
    if fused is None:
        fused = len(runs) > 1
    return {f.name: f.write(data, Path(out_dir) / f.file) for f in FORMATS if f.fused or not fused}
