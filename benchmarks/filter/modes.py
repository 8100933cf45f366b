"""Frame selection modes: kept frames on the real SimRa rides, and sign recall on simulated tours.

Two parts, each with and without the accelerometer (dropped after ingest: a phone without one):

1. **Real rides** (../shared/data/rides/simra): each ride becomes a tour (the ride file + 1 fps frames as
   tiny JPEGs + frames.csv); per mode, the frames kept and the reduction.
2. **Recall** on tours simulated along the same real rides (their speed profile, stops included; signs
   placed every ~45 m, seeds 0-3, and the real Mapillary sign layout, seed 0) and on synthetic
   stop-and-go routes (seeds 0-3, 300 frames): the simulator's truth_detections.csv says which frames
   show which sign; per mode, the share of the signs shown by the tour that >= 1 and >= 2 kept frames
   show, and the frames kept. Detection time per tour is estimated as kept frames x the shipped model's
   seconds per full-HD street photo (benchmarks/speed/results-photos.json): an estimate, not a
   measurement.

Writes modes.json and modes.md next to this script (a few minutes of one core at most).

    python benchmarks/filter/modes.py
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import pandas as pd

from geosigns.config import FilterConfig
from geosigns.filter import filter_frames, filter_report
from geosigns.ingest import load_tour
from geosigns.records import Tour
from geosigns.simulate import SimulationConfig, simulate_tour
from geosigns.simulate.trajectory import ride_trajectory
from geosigns.simulate.writer import ride_with_placeholder_frames

HERE = Path(__file__).resolve().parent
SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
RIDES = SHARED / "rides" / "simra"
MAPILLARY = SHARED / "mapillary" / "berlin-signs-237-240-241.geojson"
SPEED = HERE.parent / "speed" / "results-photos.json"  # the shipped model on full-HD street photos


def detect_s_per_frame() -> float:
    """The shipped model's median seconds per 1920x1080 street photo on 2 CPU threads, as the speed
    benchmark last measured it (an estimate's scale: absolute times depend on the CPU)."""
    return round(float(json.loads(SPEED.read_text())["shipped"]["median_s"]["total"]), 2)


DETECT_S_PER_FRAME = detect_s_per_frame()
SEEDS = (0, 1, 2, 3)
SYNTHETIC_FRAMES = 300

DEFAULT = FilterConfig()
MODES: dict[str, FilterConfig] = {
    "all": dataclasses.replace(DEFAULT, mode="all"),
    "motion": dataclasses.replace(DEFAULT, mode="motion"),
    **{
        f"adaptive {target:g}x, floor {f'{floor:g} m' if floor else 'off'}": dataclasses.replace(
            DEFAULT, mode="adaptive", target_reduction=float(target), min_frames_every_m=floor
        )
        for target in (5, 4, 3.5, 3)
        for floor in (None, 25.0, 20.0, 15.0)
    },
}


def default_name() -> str:
    """The name of the configuration FilterConfig() is (the shipped default)."""
    return next(name for name, cfg in MODES.items() if cfg == DEFAULT)


# --- part 1: the real rides ------------------------------------------------------------------------


def without_imu(tour: Tour) -> Tour:
    return dataclasses.replace(tour, accelerometer=None, gyroscope=None, magnetometer=None)


def real_rides(rides: list[Path], work: Path) -> list[dict[str, Any]]:
    rows = []
    for ride in rides:
        tour_dir = work / "real" / ride.name
        ride_with_placeholder_frames(ride, tour_dir)
        tour = load_tour(tour_dir)
        for imu, variant in (("yes", tour), ("dropped", without_imu(tour))):
            for name, cfg in MODES.items():
                started = time.perf_counter()
                report = filter_report(filter_frames(variant, cfg))
                rows.append(
                    {
                        "ride": ride.name,
                        "imu": imu,
                        "mode": name,
                        "cues": report["cues"],
                        "frames": report["frames"],
                        "kept": report["kept"],
                        "reduction_factor": report["reduction_factor"],
                        "filter_s": round(time.perf_counter() - started, 3),
                    }
                )
    return rows


# --- part 2: recall on simulated tours ---------------------------------------------------------------


def simulated_tours(rides: list[Path], work: Path) -> list[tuple[str, Path]]:
    configs: list[tuple[str, SimulationConfig]] = []
    for ride in rides:
        n = int(ride_trajectory(ride).duration_s - 11)  # the simulator pads 5 s at either end
        for seed in SEEDS:
            configs.append((f"{ride.name} s{seed}", SimulationConfig(seed=seed, n_frames=n, ride=ride)))
        if MAPILLARY.is_file():
            sim = SimulationConfig(seed=0, n_frames=n, ride=ride, mapillary=MAPILLARY)
            configs.append((f"{ride.name} mapillary", sim))
    for seed in SEEDS:
        configs.append((f"synthetic s{seed}", SimulationConfig(seed=seed, n_frames=SYNTHETIC_FRAMES)))
    out = []
    for name, sim in configs:
        tour_dir = work / "sim" / name.replace(" ", "_")
        simulate_tour(tour_dir, dataclasses.replace(sim, render=False))
        out.append((name, tour_dir))
    return out


def recall_rows(tours: list[tuple[str, Path]]) -> list[dict[str, Any]]:
    rows = []
    for name, tour_dir in tours:
        truth = pd.read_csv(tour_dir / "truth_detections.csv", dtype={"file": str})
        tour = load_tour(tour_dir)
        for imu, variant in (("yes", tour), ("dropped", without_imu(tour))):
            for mode, cfg in MODES.items():
                table = filter_frames(variant, cfg)
                kept = set(table.loc[table["keep"], "file"])
                seen = truth[truth["file"].isin(kept)].groupby("sign_id")["file"].nunique()
                n_signs = int(truth["sign_id"].nunique())
                rows.append(
                    {
                        "tour": name,
                        "imu": imu,
                        "mode": mode,
                        "cues": str(table["cues"].iat[0]),
                        "frames": len(table),
                        "kept": len(kept),
                        "signs": n_signs,
                        "seen_1": int((seen >= 1).sum()),
                        "seen_2": int((seen >= 2).sum()),
                    }
                )
    return rows


def summarize(real: list[dict[str, Any]], recall: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per mode: pooled reduction on the real rides (with / without IMU), the smallest share any real
    ride keeps, and pooled recall (>= 1, >= 2 kept frames) with frames kept and detection time."""
    real_df, rec = pd.DataFrame(real), pd.DataFrame(recall)
    out = []
    for mode in MODES:
        r, s = real_df[real_df["mode"] == mode], rec[rec["mode"] == mode]
        row: dict[str, Any] = {"mode": mode}
        for imu, key in (("yes", "imu"), ("dropped", "no_imu")):
            ri, si = r[r["imu"] == imu], s[s["imu"] == imu]
            row[f"real_reduction_{key}"] = round(ri["frames"].sum() / max(ri["kept"].sum(), 1), 2)
            row[f"real_min_kept_share_{key}"] = round(float((ri["kept"] / ri["frames"]).min()), 3)
            row[f"recall_1_{key}"] = round(si["seen_1"].sum() / si["signs"].sum(), 3)
            row[f"recall_2_{key}"] = round(si["seen_2"].sum() / si["signs"].sum(), 3)
            row[f"sim_reduction_{key}"] = round(si["frames"].sum() / max(si["kept"].sum(), 1), 2)
            row[f"sim_min_kept_share_{key}"] = round(float((si["kept"] / si["frames"]).min()), 3)
        sim = s[s["imu"] == "yes"]
        kept_per_tour = float(sim["kept"].mean())
        row["kept_per_tour"] = round(kept_per_tour, 1)
        row["detect_min_per_tour_estimate"] = round(kept_per_tour * DETECT_S_PER_FRAME / 60, 1)
        row["detect_min_per_hour_of_riding_estimate"] = round(
            3600 * sim["kept"].sum() / sim["frames"].sum() * DETECT_S_PER_FRAME / 60, 1
        )
        out.append(row)
    return out


def main() -> int:
    logging.getLogger("geosigns").setLevel(logging.ERROR)  # "no accelerometer" on purpose, 100s of times
    rides = sorted(p for p in RIDES.glob("*") if p.is_file() and p.suffix != ".md") if RIDES.is_dir() else []
    if not rides:
        print(f"skipped: no SimRa rides in {RIDES.resolve()} (the shared data folder is absent)")
        return 0
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="geosigns-modes-") as tmp:
        work = Path(tmp)
        real = real_rides(rides, work)
        tours = simulated_tours(rides, work)
        recall = recall_rows(tours)
    result = {
        "command": "python benchmarks/filter/modes.py",
        "default": default_name(),
        "default_config": dataclasses.asdict(DEFAULT),
        "detect_s_per_frame_estimate": DETECT_S_PER_FRAME,
        "summary": summarize(real, recall),
        "real_rides": real,
        "simulated": recall,
        "wall_s": round(time.perf_counter() - started, 1),
    }
    (HERE / "modes.json").write_text(dump(result))
    (HERE / "modes.md").write_text(markdown(result))
    print(markdown(result))
    return 0


def dump(result: dict[str, Any]) -> str:
    """JSON with one line per row of the long lists (readable diffs)."""
    head = {k: v for k, v in result.items() if k not in ("real_rides", "simulated")}
    text = json.dumps(head, indent=2)[:-2]
    for key in ("real_rides", "simulated"):
        rows = ",\n".join("    " + json.dumps(row) for row in result[key])
        text += f',\n  "{key}": [\n{rows}\n  ]'
    return text + "\n}\n"


def pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def markdown(result: dict[str, Any]) -> str:
    summary = result["summary"]
    sim = pd.DataFrame(result["simulated"])
    n_tours, n_signs = sim["tour"].nunique(), int(sim.drop_duplicates("tour")["signs"].sum())
    lines = [
        "# Frame selection modes: kept frames and sign recall",
        "",
        f"`{result['command']}` ({result['wall_s']:g} s). Default: **{result['default']}** "
        "(`FilterConfig()`; see *Choice* below).",
        "",
        "Real rides: the 2 SimRa rides at 1 fps, as recorded (IMU) and with the accelerometer dropped. "
        f"Recall: {n_tours} simulated tours ({n_signs} signs that some frame shows) along the real rides "
        "(signs every ~45 m, seeds 0-3; the Mapillary layout) and synthetic stop-and-go routes; a sign "
        "counts as seen when a kept frame shows it (truth_detections.csv). Detection time is an "
        f"**estimate**: kept frames x {result['detect_s_per_frame_estimate']} s, the shipped model per "
        "full-HD street photo on 2 CPU threads (benchmarks/speed/results-photos.json), not measured here.",
        "",
        "| mode | real rides: reduction (IMU / none) | least kept share of a ride (IMU / none) "
        "| recall >= 1 frame (IMU / none) | recall >= 2 frames (IMU / none) "
        "| simulated: reduction | frames kept per tour | detection per tour (est.) "
        "| detection per hour of riding (est.) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        name = f"**{s['mode']}**" if s["mode"] == result["default"] else s["mode"]
        lines.append(
            f"| {name} | {s['real_reduction_imu']}x / {s['real_reduction_no_imu']}x "
            f"| {pct(s['real_min_kept_share_imu'])} / {pct(s['real_min_kept_share_no_imu'])} "
            f"| {pct(s['recall_1_imu'])} / {pct(s['recall_1_no_imu'])} "
            f"| {pct(s['recall_2_imu'])} / {pct(s['recall_2_no_imu'])} "
            f"| {s['sim_reduction_imu']}x | {s['kept_per_tour']} "
            f"| {s['detect_min_per_tour_estimate']} min | {s['detect_min_per_hour_of_riding_estimate']} min |"
        )
    real = pd.DataFrame(result["real_rides"])
    groups = list(real.groupby(["ride", "imu"], sort=False))
    lines += [
        "",
        "Per real ride, frames kept of all (the cues that ran: with IMU speed_drop+bump, without it "
        "speed_drop):",
        "",
        "| mode | " + " | ".join(f"{ride} (IMU {imu})" for (ride, imu), _ in groups) + " |",
        "|---|" + "---|" * len(groups),
    ]
    for mode in MODES:
        cells = []
        for _, g in groups:
            r = g[g["mode"] == mode].iloc[0]
            cells.append(f"{r['kept']} of {r['frames']} ({r['cues']})")
        lines.append(f"| {mode} | " + " | ".join(cells) + " |")
    lines += ["", *choice(result), ""]
    return "\n".join(lines)


def choice(result: dict[str, Any]) -> list[str]:
    """Why the default is the default, with the figures of this run."""
    rows = {s["mode"]: s for s in result["summary"]}
    d, every, motion = rows[result["default"]], rows["all"], rows["motion"]
    cheap = rows["adaptive 5x, floor 20 m"]

    def fig(r: dict[str, Any]) -> str:
        return (
            f"{pct(r['recall_1_imu'])} of the signs in >= 1 kept frame, {pct(r['recall_2_imu'])} in >= 2, "
            f"~{r['detect_min_per_hour_of_riding_estimate']} min of detection per hour of riding (est.)"
        )

    ratio = every["kept_per_tour"] / d["kept_per_tour"]
    return [
        "## Choice",
        "",
        f"Default **{result['default']}**: {fig(d)}; {d['real_reduction_imu']}x on the real rides, with or "
        f"without accelerometer, and no ride keeps less than {pct(d['real_min_kept_share_imu'])}. "
        f"Against it: `all` {fig(every)}: the last few signs for {ratio:.1f}x the time; `motion` (the "
        f"paper's fixed thresholds) {fig(motion)}, and {pct(motion['real_min_kept_share_no_imu'])} of a "
        "ride at worst (on other SimRa rides, issue #14: 8 of 378).",
        "",
        "What buys recall is the floor, not the cues: at equal cost, frames spread along the track see "
        "far more signs than frames chosen by braking and bumps (compare `floor off` with the floors at the "
        "same target; the cues rank the rest of the budget, which is what the paper keeps them for: "
        "interesting situations). A sign is visible over roughly its last 30 m (40 m range, then it leaves "
        "the 60° view), so a frame every 15 m puts it in two frames; at 3.5x a 20 m floor leaves "
        f"{pct(rows['adaptive 3.5x, floor 20 m']['recall_2_imu'])} in >= 2 frames, 25 m "
        f"{pct(rows['adaptive 3.5x, floor 25 m']['recall_2_imu'])}, and a single sighting means one "
        "chance for the detector and a single-view position instead of a fused one. The target of 3.5x "
        "is about what the "
        "15 m floor needs on the real rides (the budget then goes to the floor and a few cue frames; at 5x "
        "the floor would exceed it and win anyway). For the paper's ~5x, `adaptive 5x, floor 20 m` "
        f"(`target_reduction = 5`, `min_frames_every_m = 20`): {fig(cheap)}.",
        "",
        "Recall here is visibility (a kept frame shows the sign, at >= 10 px), not detection; the "
        "simulated signs stand where the simulator or Mapillary put them, not where riders brake, which "
        "is where the cues could help on real rides.",
    ]


if __name__ == "__main__":
    sys.exit(main())
