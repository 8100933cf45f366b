"""Motion-filter reduction on the real SimRa rides, and the calibration of the speed-drop threshold.

Each ride in ../shared/data/rides/simra becomes a tour folder (the ride file + 1 fps frames as tiny
generated JPEGs + frames.csv), which is then run through the real commands ``geosigns inspect`` and
``geosigns filter --frames motion --format json`` (the paper's fixed thresholds), and ``geosigns filter``
with the default mode (adaptive, benchmarks/filter/modes.md) beside it. The speed-drop threshold is chosen
so that the frames of both rides together shrink about 5x under ``motion`` (paper V-B); the adaptive
mode scales it per tour. Writes reduction.json and reduction.md next to this script.

    python benchmarks/filter/reduction.py [--tours-dir DIR]   # DIR keeps the built tours
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from geosigns.config import FilterConfig
from geosigns.filter import filter_frames
from geosigns.ingest import load_tour
from geosigns.simulate.writer import ride_with_placeholder_frames

HERE = Path(__file__).resolve().parent
RIDES = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "rides" / "simra"
TARGET_REDUCTION = 5.0
THRESHOLDS_MPS2 = np.round(np.arange(0.04, 0.201, 0.01), 2)


def geosigns(*args: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "geosigns", *args], capture_output=True, text=True, check=True
    )
    return done.stdout


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tours-dir", type=Path, help="keep the built tour folders here")
    args = parser.parse_args()
    rides = sorted(p for p in RIDES.glob("*") if p.is_file() and p.suffix != ".md") if RIDES.is_dir() else []
    if not rides:
        print(f"skipped: no SimRa rides in {RIDES.resolve()} (the shared data folder is absent)")
        return 0
    work = args.tours_dir or Path(tempfile.mkdtemp(prefix="geosigns-simra-"))
    defaults = FilterConfig(mode="motion")
    per_ride, sweep_kept = [], np.zeros(len(THRESHOLDS_MPS2), dtype=int)
    for ride in rides:
        tour_dir = work / ride.name
        if tour_dir.exists():
            shutil.rmtree(tour_dir)
        ride_with_placeholder_frames(ride, tour_dir)
        inspect = json.loads(geosigns("inspect", str(tour_dir), "--format", "json"))
        report = json.loads(geosigns("filter", str(tour_dir), "--frames", "motion", "--format", "json"))
        default = json.loads(geosigns("filter", str(tour_dir), "--format", "json"))
        tour = load_tour(tour_dir)
        for i, threshold in enumerate(THRESHOLDS_MPS2):
            cfg = dataclasses.replace(defaults, speed_drop_threshold_mps2=float(threshold))
            sweep_kept[i] += int(filter_frames(tour, cfg)["keep"].sum())
        per_ride.append(
            {
                "ride": ride.name,
                "duration_s": inspect["duration_s"],
                "gps_fixes": inspect["gps_fixes"],
                "accelerometer_hz": inspect["rates_hz"]["accelerometer"],
                "frames": report["frames"],
                "kept": report["kept"],
                "reduction_factor": report["reduction_factor"],
                "reasons": report["reasons"],
                "default_mode": default["mode"],
                "default_cues": default["cues"],
                "default_kept": default["kept"],
                "default_reduction_factor": default["reduction_factor"],
            }
        )
    total = sum(r["frames"] for r in per_ride)
    pooled = total / np.maximum(sweep_kept, 1)
    best = float(THRESHOLDS_MPS2[int(np.argmin(np.abs(pooled - TARGET_REDUCTION)))])
    result = {
        "command": "python benchmarks/filter/reduction.py",
        "config": dataclasses.asdict(defaults),
        "rides": per_ride,
        "pooled_reduction_factor": round(total / sum(r["kept"] for r in per_ride), 2),
        "default_pooled_reduction_factor": round(total / sum(r["default_kept"] for r in per_ride), 2),
        "calibration": {
            "target_reduction_factor": TARGET_REDUCTION,
            "best_speed_drop_threshold_mps2": best,
            "sweep": [
                {
                    "speed_drop_threshold_mps2": float(t),
                    "kept": int(k),
                    "pooled_reduction_factor": round(float(p), 2),
                }
                for t, k, p in zip(THRESHOLDS_MPS2, sweep_kept, pooled, strict=True)
            ],
        },
    }
    (HERE / "reduction.json").write_text(json.dumps(result, indent=2) + "\n")
    (HERE / "reduction.md").write_text(markdown(result))
    print(markdown(result))
    if best != defaults.speed_drop_threshold_mps2:
        print(f"note: the default speed_drop_threshold_mps2 is not the calibrated {best}")
    return 0


def markdown(result: dict[str, Any]) -> str:
    cfg = result["config"]
    lines = [
        "# Motion-filter reduction on the real SimRa rides",
        "",
        f"`{result['command']}` — frames at 1 fps over each ride; mode `motion` (the paper's fixed "
        "thresholds), beside it the default mode (last two columns; benchmarks/filter/modes.md); "
        "thresholds: "
        f"speed σ {cfg['speed_sigma_s']} s, speed-drop threshold {cfg['speed_drop_threshold_mps2']} m/s², "
        f"bump σ {cfg['bump_short_sigma_s']} s / {cfg['bump_long_sigma_s']} s, k = {cfg['bump_k']}, "
        "de-duplication off.",
        "",
        "| ride | duration (s) | GPS fixes | frames | kept | reduction | speed_drop | bump "
        "| default mode: kept | reduction |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rides"]:
        lines.append(
            f"| {r['ride']} | {r['duration_s']:g} | {r['gps_fixes']} | {r['frames']} | {r['kept']} | "
            f"{r['reduction_factor']}x | {r['reasons'].get('speed_drop', 0)} | "
            f"{r['reasons'].get('bump', 0)} | {r['default_kept']} ({r['default_mode']}, "
            f"{r['default_cues']}) | {r['default_reduction_factor']}x |"
        )
    cal = result["calibration"]
    lines += [
        "",
        f"Pooled over both rides: **{result['pooled_reduction_factor']}x** "
        f"(target ≈ {cal['target_reduction_factor']:g}x, paper V-B). A frame can have both reasons. "
        f"The default mode: {result['default_pooled_reduction_factor']}x.",
        "",
        f"Calibration sweep (pooled reduction per threshold; nearest to target: "
        f"{cal['best_speed_drop_threshold_mps2']} m/s²):",
        "",
        "| threshold (m/s²) | kept | pooled reduction |",
        "|---|---|---|",
        *(
            f"| {s['speed_drop_threshold_mps2']:.2f} | {s['kept']} | {s['pooled_reduction_factor']}x |"
            for s in cal["sweep"]
        ),
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
