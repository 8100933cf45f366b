"""Writers, one per format: GeoJSON and GeoPackage layers, a JOSM file, a Rerun recording.

``write_outputs`` is the export stage: it writes every format for one tour (or, without the
recording, for signs fused across tours). Each file is written to a temp file and renamed into
place, so a crash leaves either the old file or the new one, never half of one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import geopandas as gpd
    import pandas as pd

    from geosigns.catalogue import Catalogue
    from geosigns.records import Tour

GPKG_NAME = "signs.gpkg"
OSM_NAME = "signs.osm"
RRD_NAME = "tour.rrd"


@dataclass(frozen=True)
class TourRun:
    """One tour's tables as the writers need them: the ingested tour, filter verdicts, boxes."""

    tour: Tour
    decisions: pd.DataFrame  # file, time_s, keep, reasons
    detections: pd.DataFrame  # DETECTION_COLUMNS


def write_outputs(
    out_dir: Path,
    runs: Mapping[str, TourRun],
    signs: gpd.GeoDataFrame,
    observations: gpd.GeoDataFrame,
    catalogue: Catalogue | None = None,
    *,
    recording: bool = True,
) -> dict[str, Path]:
    """Write signs.gpkg (signs, observations, track, frames), signs.osm and, for one tour, tour.rrd."""
    from geosigns.export.gpkg import write_gpkg
    from geosigns.export.layers import frames_layer, track_layer
    from geosigns.export.osm import write_osm

    out_dir = Path(out_dir)
    tours = {name: run.tour for name, run in runs.items()}
    layers = {
        "signs": signs,
        "observations": observations,
        "track": track_layer(tours),
        "frames": frames_layer(
            tours,
            {name: run.decisions for name, run in runs.items()},
            {name: run.detections for name, run in runs.items()},
        ),
    }
    written = {
        "gpkg": write_gpkg(out_dir / GPKG_NAME, layers),
        "osm": write_osm(signs, out_dir / OSM_NAME, catalogue),
    }
    if recording and len(runs) == 1:
        from geosigns.export.rerun import write_recording

        (name, run), *_ = runs.items()
        written["rrd"] = write_recording(
            out_dir / RRD_NAME,
            tour=run.tour,
            decisions=run.decisions,
            detections=run.detections,
            observations=observations,
            signs=signs,
            name=name,
        )
    return written
