"""What ``geosigns inspect`` reports about a loaded tour: counts, rates, GPS quality, camera, problems."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pandas as pd

from geosigns.geometry import iso_utc
from geosigns.records import Tour


def _rate_hz(series: pd.DataFrame | None) -> float | None:
    """Median sampling rate; the median ignores pauses and bursts."""
    if series is None or len(series) < 2:
        return None
    step = float(np.median(np.diff(series["time_s"].to_numpy())))
    return round(1.0 / step, 3) if step > 0 else None


def _utc(time_s: float) -> str:
    return iso_utc(time_s)


def summarize_tour(tour: Tour) -> dict[str, Any]:
    times = tour.frames["time_s"]
    accuracy = tour.gps["accuracy_m"].dropna()
    return {
        "tour": str(tour.root),
        "source": tour.source,
        "frames": len(tour.frames),
        "start": _utc(times.iat[0]),
        "end": _utc(times.iat[-1]),
        "duration_s": round(float(times.iat[-1] - times.iat[0]), 1),
        "rates_hz": {
            "frames": _rate_hz(tour.frames),
            "gps": _rate_hz(tour.gps),
            "accelerometer": _rate_hz(tour.accelerometer),
            "gyroscope": _rate_hz(tour.gyroscope),
            "magnetometer": _rate_hz(tour.magnetometer),
        },
        "gps_fixes": len(tour.gps),
        "gps_accuracy_m": (
            {
                "fixes_with_accuracy": len(accuracy),
                "read_as": tour.accuracy_kind,
                **{
                    name: round(float(np.percentile(accuracy, q)), 2)
                    for name, q in (("min", 0), ("p50", 50), ("p90", 90), ("max", 100))
                },
            }
            if len(accuracy)
            else None
        ),
        "camera": dataclasses.asdict(tour.camera),
        "problems": list(tour.problems),
    }


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as aligned text lines."""
    camera = summary["camera"]
    size = (
        f"{camera['image_width_px']}x{camera['image_height_px']} px"
        if camera["image_width_px"]
        else "size unknown"
    )
    rates = ", ".join(f"{k} {v:g} Hz" for k, v in summary["rates_hz"].items() if v is not None)
    acc = summary["gps_accuracy_m"]
    accuracy = (
        f"min {acc['min']:g}, median {acc['p50']:g}, p90 {acc['p90']:g}, max {acc['max']:g} m "
        f"({acc['fixes_with_accuracy']} of {summary['gps_fixes']} fixes)"
        + ("" if acc["read_as"] == "radius68" else f", 68 % radius from the source's {acc['read_as']}")
        if acc
        else "not reported"
    )
    lines = [
        f"tour:          {summary['tour']} ({summary['source']})",
        f"frames:        {summary['frames']}",
        f"time:          {summary['start']} to {summary['end']} ({summary['duration_s']:g} s)",
        f"rates:         {rates}",
        f"gps accuracy:  {accuracy}",
        f"camera:        hfov {camera['hfov_deg']:.1f} deg, {size} (from {camera['source']})",
        *([f"filter:        {_filter_line(summary['filter'])}"] if summary.get("filter") else []),
        f"problems:      {len(summary['problems']) or 'none'}",
        *(f"  - {line}" for line in summary["problems"]),
    ]
    return "\n".join(lines)


def _filter_line(f: dict[str, Any]) -> str:
    """``adaptive (speed_drop+bump), kept 72 of 359 (5x)``: what the filter will do with the tour."""
    factor = f"{f['reduction_factor']:g}x" if f.get("reduction_factor") else "nothing kept"
    return f"{f['mode']} ({f['cues']}), kept {f['kept']} of {f['frames']} ({factor})"
