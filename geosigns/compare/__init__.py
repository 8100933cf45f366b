"""``geosigns compare``: what OSM is missing — new signs, changed signs, and the way tags signs imply.

``compare_outputs(out_dir, extract, review_dir)`` reads the fused signs of a processed output folder
(``signs.geojson``), the OSM extract around them (``extract.py``), matches them (``match.py``) and
writes the review (``review.py``): ``review.geojson``, ``review.gpkg`` (layer ``review``) and
``new-signs.osm`` (JOSM, upload blocked, only the NEW signs). ``OUT/signs.gpkg`` is left as
``process`` wrote it. Existing review files are replaced only with ``force``; the three files appear
together or not at all.
"""

from __future__ import annotations

import datetime
import json
import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from geosigns.compare.extract import BoundingBox, ExtractError, OsmExtract, read_extract
from geosigns.compare.match import STATUSES, CompareConfig, Finding, SeenSign, match_signs
from geosigns.compare.review import NEW_SIGNS_OSM, REVIEW_GEOJSON, REVIEW_GPKG, write_review
from geosigns.errors import GeosignsError, OutputExistsError

if TYPE_CHECKING:
    import geopandas as gpd

__all__ = [
    "STATUSES",
    "CompareConfig",
    "CompareResult",
    "ExtractError",
    "Finding",
    "NotProcessedError",
    "OsmExtract",
    "SeenSign",
    "compare_outputs",
    "read_extract",
]

log = logging.getLogger(__name__)

SIGNS_NAME = "signs.geojson"
REVIEW_FILES = (REVIEW_GEOJSON, REVIEW_GPKG, NEW_SIGNS_OSM)


class NotProcessedError(GeosignsError):
    """The output folder holds no (finished) ``geosigns process`` run."""


@dataclass(frozen=True)
class CompareResult:
    out_dir: Path
    extract: Path
    review_dir: Path
    n_signs: int
    findings: tuple[Finding, ...]
    without_way: tuple[int, ...]  # sign_ids that imply way tags but have no governed way in OSM
    outputs: dict[str, Path] = field(default_factory=dict)
    same_in_files: bool = True  # False: the SAME findings (counted all the same) left out of the files

    @property
    def counts(self) -> dict[str, int]:
        counted = Counter(f.status for f in self.findings)
        return {status: counted.get(status, 0) for status in STATUSES}

    def to_json(self) -> dict[str, Any]:
        return {
            "out_dir": str(self.out_dir),
            "extract": str(self.extract),
            "review_dir": str(self.review_dir),
            "signs": self.n_signs,
            "counts": self.counts,
            "same_in_files": self.same_in_files,
            "signs_without_governed_way": list(self.without_way),
            "outputs": {k: str(v) for k, v in self.outputs.items()},
        }

    def summary(self) -> str:
        """A few lines for the terminal."""
        c = self.counts
        lines = [
            f"{self.n_signs} signs of {self.out_dir} against {self.extract.name}: "
            f"{c['NEW']} new, {c['CHANGED']} changed, {c['SAME']} already in OSM"
            + ("" if self.same_in_files else " (left out of the files)"),
            f"{c['WAY_TAGS']} ways lack or contradict tags their signs imply"
            + (f"; {len(self.without_way)} signs govern no mapped way nearby" if self.without_way else ""),
        ]
        todo = [f for f in self.findings if f.status != "SAME"][:5]
        lines += [f"  {f.status:<8} {f.traffic_sign:<16} {f.suggestion}" for f in todo]
        rest = sum(1 for f in self.findings if f.status != "SAME") - len(todo)
        if rest > 0:
            lines.append(f"  ... and {rest} more")
        lines.append(
            f"review in {self.review_dir}: "
            + ", ".join(p.name for p in self.outputs.values())
            + " — check every change on the photos before editing OSM"
        )
        return "\n".join(lines)


def compare_outputs(
    out_dir: Path,
    extract: Path,
    review_dir: Path | None = None,
    *,
    config: CompareConfig | None = None,
    catalogue_path: Path | None = None,
    force: bool = False,
    include_same: bool = True,
) -> CompareResult:
    """Compare the fused signs of ``out_dir`` (a ``geosigns process`` output) with an OSM extract.

    ``review_dir`` defaults to ``out_dir``. ``include_same=False`` leaves SAME findings out of the
    files (a MapRoulette challenge needs only what to fix). Raises GeosignsError subclasses with a
    one-line message: NotProcessedError, ExtractError, OutputExistsError.
    """
    from geosigns.catalogue import load_catalogue

    cfg = config or CompareConfig()
    out_dir = Path(out_dir)
    review_dir = Path(review_dir) if review_dir is not None else out_dir
    signs_gdf = read_signs(out_dir)
    targets = [review_dir / name for name in REVIEW_FILES]
    existing = [p for p in targets if p.exists()]
    if existing and not force:
        raise OutputExistsError(f"{existing[0]} exists; pass --force to overwrite the review")
    catalogue = load_catalogue(catalogue_path)
    signs = seen_signs(signs_gdf)
    tour_area = _tour_area(signs, out_dir)
    osm = read_extract(Path(extract), tour_area.expanded(cfg.read_margin_m), tour_area)
    matches = match_signs(signs, osm, catalogue, cfg)
    written_findings = [f for f in matches.findings if include_same or f.status != "SAME"]
    new_ids = {i for f in matches.findings if f.status == "NEW" for i in f.sign_ids}
    new_signs = signs_gdf[signs_gdf["sign_id"].isin(new_ids)] if len(signs_gdf) else signs_gdf
    try:
        written = write_review(review_dir, written_findings, new_signs, catalogue)
    except OSError as exc:
        raise GeosignsError(f"cannot write the review into {review_dir}: {exc.strerror or exc}") from exc
    result = CompareResult(
        out_dir,
        Path(extract),
        review_dir,
        len(signs),
        matches.findings,
        matches.without_way,
        dict(written),
        same_in_files=include_same,
    )
    log.info("compare: %s", result.counts)
    return result


def read_signs(out_dir: Path) -> gpd.GeoDataFrame:
    """``OUT/signs.geojson`` of a finished run; NotProcessedError says what to run otherwise."""
    import numpy as np
    import pandas as pd

    from geosigns.export.geojson import read_geojson

    path = out_dir / SIGNS_NAME
    if not out_dir.is_dir() or not path.is_file():
        raise NotProcessedError(
            f"{out_dir} holds no {SIGNS_NAME}: it was never processed; "
            f"run `geosigns process TOUR_DIR -o {out_dir}` first"
        )
    for stage in ("localize", "fuse"):
        report = out_dir / "reports" / f"{stage}.json"
        try:
            finished = json.loads(report.read_text(encoding="utf-8")).get("finished", True)
        except (OSError, ValueError, AttributeError):
            continue
        if finished is False:
            raise NotProcessedError(
                f"processing of {out_dir} did not finish (reports/{stage}.json); "
                f"run `geosigns process TOUR_DIR -o {out_dir}` again"
            )
    try:
        signs = read_geojson(path)
    except Exception as exc:  # pyogrio raises several unrelated types for unreadable files
        raise NotProcessedError(
            f"{path} is not readable ({exc}); run `geosigns process TOUR_DIR -o {out_dir} --force`"
        ) from exc
    missing = {"traffic_sign", "geometry"} - set(signs.columns)
    if len(signs) and missing:
        raise NotProcessedError(
            f"{path} lacks {', '.join(sorted(missing))}: it is not a geosigns signs layer"
        )
    if len(signs) and (signs.geometry.isna() | signs.geometry.is_empty | (signs.geom_type != "Point")).any():
        raise NotProcessedError(
            f"{path}: a sign without a point (a hand edit?); give each feature a Point geometry, or run "
            f"`geosigns process TOUR_DIR -o {out_dir} --force` again"
        )
    if "sign_id" not in signs.columns:
        signs["sign_id"] = range(len(signs))
    ids = pd.to_numeric(signs["sign_id"], errors="coerce")
    if len(signs) and not (np.isfinite(ids) & (ids == np.round(ids))).all():
        raise NotProcessedError(
            f"{path}: a sign_id that is no whole number (a hand edit?); give each feature its number, or run "
            f"`geosigns process TOUR_DIR -o {out_dir} --force` again"
        )
    signs["sign_id"] = ids.astype(np.int64)
    return signs


def seen_signs(signs: gpd.GeoDataFrame) -> list[SeenSign]:
    out = []
    for i, row in enumerate(signs.itertuples(index=False)):
        get = row._asdict().get
        frames = get("frames")
        listed = frames is not None and not isinstance(frames, str | float)
        out.append(
            SeenSign(
                sign_id=int(get("sign_id", i)),
                traffic_sign=str(get("traffic_sign")),
                lon=float(row.geometry.x),
                lat=float(row.geometry.y),
                accuracy_m=_number(get("accuracy_m")),
                direction_deg=_number(get("direction")),
                first_seen=_text(get("first_seen")),
                last_seen=_text(get("last_seen")),
                frames=tuple(str(f) for f in frames) if listed else (),
            )
        )
    return out


def _tour_area(signs: list[SeenSign], out_dir: Path) -> BoundingBox:
    """The signs' bounding box; without signs, the frames' positions (frames.csv)."""
    if signs:
        return BoundingBox.around([s.lon for s in signs], [s.lat for s in signs])
    import pandas as pd

    for path in [out_dir / "frames.csv", *sorted(out_dir.glob("*/frames.csv"))]:
        try:
            frames = pd.read_csv(path, usecols=["lat", "lon"]).dropna()
        except (OSError, ValueError):
            continue
        if len(frames):
            return BoundingBox.around(frames["lon"], frames["lat"])
    raise NotProcessedError(f"{out_dir} has no signs and no frame positions: nothing to compare")


def _number(value: object) -> float | None:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def _text(value: object) -> str | None:
    """ISO 8601 text; GDAL reads the ISO strings of signs.geojson back as datetimes."""
    import pandas as pd

    if isinstance(value, str):
        return value or None
    if isinstance(value, pd.Timestamp | datetime.datetime) and not pd.isna(value):
        stamp = pd.Timestamp(value)
        stamp = stamp.tz_localize("UTC") if stamp.tzinfo is None else stamp.tz_convert("UTC")
        return stamp.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"
    return None
