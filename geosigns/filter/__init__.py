"""Frame selection (paper V-B): which frames go on to detection, and why each was kept.

Three modes (``FilterConfig.mode``): ``all`` keeps every frame; ``motion`` keeps the frames taken while
slowing down or on a bump, at the paper's fixed thresholds; ``adaptive`` (the default) ranks the frames
of each tour by the same cues and keeps the best ``1 / target_reduction`` of them, a floor included that
leaves no more than ``min_frames_every_m`` metres (or ``min_frames_every_s`` seconds) between kept frames
(``select.py``). The cues run on what the tour has: ``speed_drop`` needs speeds (GPS speed, else
derived from the frame positions), ``bump`` an accelerometer; with neither, ``adaptive`` samples evenly
in ``time``. Tours of at most ``keep_all_max_frames`` frames keep them all.

``filter_frames`` returns one row per frame (FILTER_COLUMNS): file, time_s, keep, reasons (";"-joined:
``speed_drop``, ``bump``, ``floor``, ``time``, ``all``, ``short_tour``; "" when dropped), the cue values
speed_change_mps2 and bump_ratio, the combined ``score``, and on every row the ``mode`` and the ``cues``
that ran (``speed_drop+bump``, ``speed_drop``, ``bump`` or ``none``).
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any

import numpy as np
import pandas as pd

from geosigns.config import FILTER_MODES, FilterConfig
from geosigns.filter.dedup import dedup_mask
from geosigns.filter.motion import bump_ratio, speed_change_mps2
from geosigns.filter.select import adaptive_selection
from geosigns.geometry import iso_utc, local_xy_m
from geosigns.records import Tour

log = logging.getLogger(__name__)
__all__ = [
    "FILTER_COLUMNS",
    "MODES",
    "available_cues",
    "describe",
    "filter_frames",
    "filter_report",
    "format_filter_report",
]

MODES = FILTER_MODES
FILTER_COLUMNS = (
    "file",
    "time_s",
    "keep",
    "reasons",
    "speed_change_mps2",
    "bump_ratio",
    "score",
    "mode",
    "cues",
)
CUES = ("speed_drop", "bump")


def speed_series(tour: Tour) -> pd.DataFrame | None:
    """time_s, speed_mps for the speed-drop cue: GPS speed (ingest fills it from the fixes), else the
    frames' speeds, else speeds derived from the frame positions; None when no speed can be had."""
    gps = tour.gps
    if "speed_mps" in gps and np.isfinite(gps["speed_mps"].to_numpy(dtype=float)).sum() >= 2:
        return gps[["time_s", "speed_mps"]]
    frames = tour.frames
    t = frames["time_s"].to_numpy(dtype=float)
    if len(t) < 2 or t[-1] <= t[0]:
        return None
    speed = frames["speed_mps"].to_numpy(dtype=float)
    if np.isfinite(speed).sum() >= 2:
        return pd.DataFrame({"time_s": t, "speed_mps": speed})
    distance = track_distance_m(frames)
    if not np.isfinite(distance).all() or distance[-1] <= 0:
        return None
    return pd.DataFrame({"time_s": t, "speed_mps": np.gradient(distance, t)})


def track_distance_m(frames: pd.DataFrame) -> np.ndarray:
    """Metres travelled along the frame positions from the first frame (NaN positions count 0)."""
    lat, lon = frames["lat"].to_numpy(dtype=float), frames["lon"].to_numpy(dtype=float)
    if len(lat) == 0:
        return np.zeros(0)
    known = np.isfinite(lat) & np.isfinite(lon)
    if not known.any():
        return np.zeros(len(lat))
    x, y = local_xy_m(lat, lon, float(lat[known][0]), float(lon[known][0]))
    step = np.nan_to_num(np.hypot(np.diff(x), np.diff(y)), nan=0.0)
    return np.concatenate([[0.0], np.cumsum(step)])


def available_cues(tour: Tour) -> tuple[str, ...]:
    """The cues a tour's sensors allow: ``speed_drop`` (speeds), ``bump`` (an accelerometer)."""
    speed = speed_series(tour)
    has_bump = tour.accelerometer is not None and len(tour.accelerometer) >= 2
    return tuple(name for name, ok in (("speed_drop", speed is not None), ("bump", has_bump)) if ok)


def filter_frames(tour: Tour, cfg: FilterConfig) -> pd.DataFrame:
    """One row per frame (FILTER_COLUMNS), kept as ``cfg.mode`` says (module docstring)."""
    frames = tour.frames
    n = len(frames)
    at_s = frames["time_s"].to_numpy(dtype=float)
    speed = speed_series(tour)
    change = np.full(n, np.nan) if speed is None else speed_change_mps2(speed, at_s, cfg.speed_sigma_s)
    ratio = bump_ratio(tour.accelerometer, at_s, cfg.bump_short_sigma_s, cfg.bump_long_sigma_s)
    cues = available_cues(tour)
    drop = -np.nan_to_num(change, nan=0.0)
    scores = {
        "speed_drop": drop / cfg.speed_drop_threshold_mps2 if cfg.speed_drop_threshold_mps2 > 0 else drop,
        "bump": np.nan_to_num(ratio, nan=0.0) / cfg.bump_k,
    }
    scores = {name: np.clip(s, 0.0, None) for name, s in scores.items() if name in cues}
    score = np.max(np.vstack(list(scores.values())), axis=0) if scores else np.zeros(n)
    reasons: list[list[str]] = [[] for _ in range(n)]

    def add(mask: np.ndarray, name: str) -> None:
        for i in map(int, np.flatnonzero(mask)):
            reasons[i].append(name)

    if cfg.mode == "all" or n <= cfg.keep_all_max_frames:
        add(np.ones(n, dtype=bool), "all" if cfg.mode == "all" else "short_tour")
    elif cfg.mode == "motion":
        if "bump" not in cues:
            log.warning("%s: no accelerometer data; only the speed-drop cue is used", tour.root.name)
        fired = {name: s > 1.0 for name, s in scores.items()}
        # a speed-drop threshold of 0 keeps every slowing down
        if "speed_drop" in fired and cfg.speed_drop_threshold_mps2 == 0:
            fired["speed_drop"] = scores["speed_drop"] > 0
        candidates = np.logical_or.reduce([*fired.values(), np.zeros(n, dtype=bool)])
        keep = dedup_mask(frames, candidates, cfg.dedup_min_distance_m, cfg.dedup_min_turn_deg)
        for name, mask in fired.items():
            add(keep & mask, name)
        if not keep.any():
            log.warning("%s: the motion filter kept no frame (cues: %s)", tour.root.name, _cues(cues))
    else:
        budget = max(1, round(n / cfg.target_reduction))
        cue, floor, fill, threshold = adaptive_selection(
            score,
            track_distance_m(frames),
            at_s,
            budget,
            cfg.min_frames_every_m,
            cfg.min_frames_every_s,
            thin=lambda c: dedup_mask(frames, c, cfg.dedup_min_distance_m, cfg.dedup_min_turn_deg),
        )
        for name, s in scores.items():
            add(cue & (s >= (threshold or 0.0)) & (s > 0), name)
        add(floor, "floor")
        add(fill, "time")
        if not cues:
            log.warning("%s: no speed and no accelerometer; frames are kept evenly in time", tour.root.name)
    keep_out = np.array([bool(r) for r in reasons], dtype=bool)
    return pd.DataFrame(
        {
            "file": frames["file"].to_numpy(),
            "time_s": at_s,
            "keep": keep_out,
            "reasons": [";".join(r) for r in reasons],
            "speed_change_mps2": change,
            "bump_ratio": ratio,
            "score": np.round(score, 6),
            "mode": cfg.mode,
            "cues": _cues(cues),
        },
        columns=list(FILTER_COLUMNS),
    )


def _cues(cues: tuple[str, ...]) -> str:
    return "+".join(cues) or "none"


def filter_report(table: pd.DataFrame) -> dict[str, Any]:
    """The filter's result for people and scripts: mode, the cues that ran, counts, reduction factor,
    the adaptive threshold (the lowest score a frame was kept for), and each kept frame's reasons."""
    kept = table[table["keep"]]
    reasons = [str(r).split(";") for r in kept["reasons"]]
    by_cue = kept["score"][kept["reasons"].str.contains("speed_drop|bump", regex=True)]
    mode = str(table["mode"].iat[0]) if len(table) else "-"
    return {
        "mode": mode,
        "cues": str(table["cues"].iat[0]) if len(table) else "none",
        "frames": len(table),
        "kept": len(kept),
        "reduction_factor": round(len(table) / len(kept), 2) if len(kept) else None,
        "threshold_score": (
            round(float(pd.to_numeric(by_cue).min()), 4) if mode == "adaptive" and len(by_cue) else None
        ),
        "reasons": dict(Counter(name for names in reasons for name in names)),
        "kept_frames": [
            {"file": file, "time": _utc(time_s), "time_s": float(time_s), "reasons": names}
            for file, time_s, names in zip(kept["file"], kept["time_s"], reasons, strict=True)
        ],
    }


def describe(report: dict[str, Any]) -> str:
    """One line: ``adaptive (speed_drop+bump), kept 72 of 359``."""
    return f"{report['mode']} ({report['cues']}), kept {report['kept']} of {report['frames']}"


def format_filter_report(report: dict[str, Any]) -> str:
    """A count line, then one tab-separated line per kept frame."""
    by_reason = ", ".join(f"{name} {count}" for name, count in report["reasons"].items()) or "none kept"
    head = f"{describe(report)} frames (reduction {report['reduction_factor'] or '-'}x; {by_reason})"
    lines = (f"{f['file']}\t{f['time']}\t{';'.join(f['reasons'])}" for f in report["kept_frames"])
    return "\n".join([head, *lines])


def _utc(time_s: float) -> str:
    return iso_utc(time_s, timespec="auto")
