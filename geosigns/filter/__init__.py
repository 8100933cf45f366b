"""Motion filter (paper V-B): keep the frames taken while slowing down or on a bump, say why for each.

``filter_frames`` returns one row per frame: file, time_s, keep, reasons (";"-joined cue names, "" when
dropped), plus the cue values speed_change_mps2 and bump_ratio so that thresholds can be checked.
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any

import numpy as np
import pandas as pd

from geosigns.config import FilterConfig
from geosigns.filter.dedup import dedup_mask
from geosigns.filter.motion import bump_ratio, speed_change_mps2
from geosigns.geometry import iso_utc
from geosigns.records import Tour

log = logging.getLogger(__name__)
__all__ = ["FILTER_COLUMNS", "filter_frames", "filter_report", "format_filter_report"]

FILTER_COLUMNS = ("file", "time_s", "keep", "reasons", "speed_change_mps2", "bump_ratio")


def filter_frames(tour: Tour, cfg: FilterConfig) -> pd.DataFrame:
    """One row per frame (FILTER_COLUMNS): kept when either cue fires, then de-duplicated if configured."""
    frames = tour.frames
    at_s = frames["time_s"].to_numpy(dtype=float)
    change = speed_change_mps2(tour.gps, at_s, cfg.speed_sigma_s)
    ratio = bump_ratio(tour.accelerometer, at_s, cfg.bump_short_sigma_s, cfg.bump_long_sigma_s)
    if tour.accelerometer is None:
        log.warning("%s: no accelerometer data; only the speed-drop cue is used", tour.root.name)
    cues = {
        "speed_drop": np.nan_to_num(change, nan=0.0) < -cfg.speed_drop_threshold_mps2,
        "bump": np.nan_to_num(ratio, nan=0.0) > cfg.bump_k,
    }
    candidates = np.logical_or.reduce(list(cues.values()))
    keep = dedup_mask(frames, candidates, cfg.dedup_min_distance_m, cfg.dedup_min_turn_deg)
    reasons = [
        ";".join(name for name, fired in cues.items() if fired[i]) if keep[i] else ""
        for i in range(len(keep))
    ]
    return pd.DataFrame(
        {
            "file": frames["file"].to_numpy(),
            "time_s": at_s,
            "keep": keep,
            "reasons": reasons,
            "speed_change_mps2": change,
            "bump_ratio": ratio,
        },
        columns=list(FILTER_COLUMNS),
    )


def filter_report(table: pd.DataFrame) -> dict[str, Any]:
    """The filter's result for people and scripts: counts, reduction factor, and each kept frame's reasons."""
    kept = table[table["keep"]]
    reasons = [str(r).split(";") for r in kept["reasons"]]
    return {
        "frames": len(table),
        "kept": len(kept),
        "reduction_factor": round(len(table) / len(kept), 2) if len(kept) else None,
        "reasons": dict(Counter(name for names in reasons for name in names)),
        "kept_frames": [
            {"file": file, "time": _utc(time_s), "time_s": float(time_s), "reasons": names}
            for file, time_s, names in zip(kept["file"], kept["time_s"], reasons, strict=True)
        ],
    }


def format_filter_report(report: dict[str, Any]) -> str:
    """A count line, then one tab-separated line per kept frame."""
    by_reason = ", ".join(f"{name} {count}" for name, count in report["reasons"].items()) or "no cue fired"
    head = (
        f"kept {report['kept']} of {report['frames']} frames "
        f"(reduction {report['reduction_factor'] or '-'}x; {by_reason})"
    )
    lines = (f"{f['file']}\t{f['time']}\t{';'.join(f['reasons'])}" for f in report["kept_frames"])
    return "\n".join([head, *lines])


def _utc(time_s: float) -> str:
    return iso_utc(time_s, timespec="auto")
