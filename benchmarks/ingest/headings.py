"""Frame headings: the GPS course alone against the gyro-aided heading (geosigns.ingest.heading).

Simulated tours (no images; ``geosigns.simulate`` defaults, synthetic routes) know the true heading of
every frame: the table gives the heading error of the course alone and of the aided heading as ingest
writes it. The two real SimRa rides in ../shared (read-only shared data; skipped with a note when
missing) have no true heading: for them the gate's own figures are shown, the RMS difference from the
moving fixes' course of the aided heading and of the course smoothed alone (the gyroscope is used only
when the first is below 0.9 × the second).

    python benchmarks/ingest/headings.py [--seeds 3] [--frames 300]

Writes headings.md and headings.json next to this script; about a minute.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from geosigns.ingest import load_tour
from geosigns.ingest.heading import GYRO_MUST_EXPLAIN, gyro_aided_heading, yaw_rate
from geosigns.ingest.simra import read_simra
from geosigns.ingest.track import clean_gps, clean_sensor
from geosigns.provenance import git_revision
from geosigns.simulate import SimulationConfig, simulate_tour

HERE = Path(__file__).resolve().parent
RIDES = HERE.parents[1] / ".." / "shared" / "data" / "rides" / "simra"


def _wrap(deg: np.ndarray) -> np.ndarray:
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


def simulated(seed: int, frames: int, tmp: Path) -> dict[str, Any]:
    tour_dir = tmp / f"sim-{seed}"
    simulate_tour(tour_dir, SimulationConfig(seed=seed, n_frames=frames, render=False))
    aided = load_tour(tour_dir).frames.set_index("file")
    plain = load_tour(_without_gyroscope(tour_dir, tmp)).frames.set_index("file")
    truth = pd.read_csv(tour_dir / "truth_track.csv").set_index("file")["heading_deg"]
    row: dict[str, Any] = {"tour": f"synthetic seed {seed}", "frames": len(aided)}
    for name, frames_ in (("course", plain), ("aided", aided)):
        err = np.abs(_wrap(frames_["heading_deg"] - truth.loc[frames_.index]))
        row[f"{name}_rms_deg"] = round(float(np.sqrt(np.mean(err**2))), 2)
        row[f"{name}_p90_deg"] = round(float(np.quantile(err, 0.9)), 2)
    return row


def _without_gyroscope(tour_dir: Path, tmp: Path) -> Path:
    copy = tmp / f"{tour_dir.name}-no-gyro"
    shutil.copytree(tour_dir, copy)
    (copy / "gyroscope.csv").unlink()
    return copy


def real_ride(path: Path) -> dict[str, Any]:
    ride = read_simra(path)
    gps, _ = clean_gps(ride.gps, path.name)
    gyro, _ = clean_sensor(ride.gyroscope, path.name)
    acc, _ = clean_sensor(ride.accelerometer, path.name)
    if gyro is None or acc is None:
        return {"ride": path.name, "note": "no usable gyroscope or accelerometer"}
    t = gps["time_s"].to_numpy(dtype=float)
    args = (t, t, gps["course_deg"].to_numpy(dtype=float), gps["speed_mps"].to_numpy(dtype=float))
    gyro_t = gyro["time_s"].to_numpy(dtype=float)
    _, aided = gyro_aided_heading(*args, gyro_t, yaw_rate(gyro, acc))
    _, alone = gyro_aided_heading(*args, gyro_t, np.zeros(len(gyro_t)))
    return {
        "ride": path.name,
        "aided_vs_course_rms_deg": round(aided, 1),
        "smoothed_vs_course_rms_deg": round(alone, 1),
        "gyroscope_used": bool(aided < GYRO_MUST_EXPLAIN * alone),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        sims = [simulated(seed, args.frames, Path(tmp)) for seed in range(args.seeds)]
    rides = []
    if RIDES.is_dir():
        rides = [real_ride(p) for p in sorted(RIDES.iterdir()) if p.is_file() and not p.suffix]
    else:
        print(f"note: {RIDES} is missing: real rides skipped", file=sys.stderr)
    report = {
        "command": " ".join(
            ["python", "benchmarks/ingest/headings.py", *(argv if argv is not None else sys.argv[1:])]
        ),
        "git_revision": git_revision(),
        "simulated": sims,
        "real_rides": rides,
    }
    (HERE / "headings.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    lines = [
        "# Frame headings: GPS course alone vs gyro-aided (benchmarks/ingest/headings.py)",
        "",
        f"`{report['command']}` at {report['git_revision'][:10]}. Heading error of every frame against the "
        "simulator's true heading:",
        "",
        "| tour | frames | course RMS [°] | course p90 [°] | aided RMS [°] | aided p90 [°] |",
        "|---|---|---|---|---|---|",
        *(
            f"| {r['tour']} | {r['frames']} | {r['course_rms_deg']} | {r['course_p90_deg']} | "
            f"{r['aided_rms_deg']} | {r['aided_p90_deg']} |"
            for r in sims
        ),
        "",
        "Real SimRa rides (no true heading): the gate's RMS differences from the moving fixes' course.",
        "",
        "| ride | aided [°] | course smoothed alone [°] | gyroscope used |",
        "|---|---|---|---|",
        *(
            f"| {r['ride']} | {r.get('aided_vs_course_rms_deg')} | {r.get('smoothed_vs_course_rms_deg')} | "
            f"{r.get('gyroscope_used')} |"
            for r in rides
        ),
    ]
    (HERE / "headings.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
