"""End to end: `geosigns process` on simulated tours, scored as a mapper sees it — the fused signs.

Tours are simulated along the real SimRa rides in ../shared/data/rides/simra with the real sign
positions of ../shared/data/mapillary (read-only shared data; without it, synthetic routes only) and
on synthetic routes, rendered at 1280×720 — the posts in front of real street photos (``--backdrop
photos``, the default: GTSDB test frames 500–599 without a catalogue sign, never trained on, read from
../shared/data/gtsdb) or of the simulator's drawn façades and road (``--backdrop drawn``). Each is
processed with the shipped model (or ``--model``) and default settings, exactly as a user runs it
(`geosigns process TOUR -o OUT`, a new process per tour). Per tour:

- recall: true main signs (seen in at least one frame) with a fused sign of the same main class
  within 15 m (one-to-one, nearest first); precision: fused signs that matched;
- the error of the matched signs, and the GPS floor (the mean GPS error over the frames that show the
  sign: what no fusion can remove from one pass); ``accuracy_m`` coverage;
- the wall time of `process` and the kept frames;
- what ``[localize] min_single_view_score`` would do, by re-scoring the same signs without those seen
  in one frame below each threshold.

    python benchmarks/tours/run.py [--frames 300] [--synthetic 2] [--pitch DEG] [--size WxH] [--hfov DEG]
        [--sign-sizes catalogue|classes] [--gps-bursts RATE] [--backdrop photos|drawn] [--model M]
        [--keep DIR] [--out benchmarks/tours]
    python benchmarks/tours/run.py --rescore DIR [--relocalize [--localize KEY=VALUE ...]] [--out ...]

The README's figures come from ``--synthetic 8 --keep DIR`` (10 tours); ``--rescore DIR`` scores a kept
run again without processing, ``--relocalize`` maps its kept detections again first (after a localize
change), with ``--localize`` settings if given.

``--pitch`` tilts the simulated camera up (a phone on a handlebar is rarely level): localize measures the
tilt from its signs' boxes before its height check (docs/localization.md, *Fusion* 8). ``--size`` and
``--hfov`` render another camera (a phone filming full HD through a wider lens: ``--size 1920x1080
--hfov 70``); ``--sign-sizes classes`` gives the posts VwV-StVO size classes 1-3 at 1:3:1 instead of the
catalogue's size. The routes, posts and GPS errors stay those of the defaults (own random streams);
the camera changes the frames and which of them show a sign. ``--gps-bursts RATE`` adds multipath
bursts to the GPS (from RATE of the fixes on, 8 s of fixes 15 m off; ingest shifts them back), the
other GPS errors unchanged.

Writes results.md and results.json. About 10 minutes on 2 cores at the default ``--synthetic 2``;
35–60 minutes for the README's 10 tours.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import geopandas as gpd
import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from geosigns.errors import GeosignsError
from geosigns.geometry import LocalFrame
from geosigns.localize.project import geodesic_distance_m
from geosigns.provenance import git_revision
from geosigns.simulate import SIZE_CLASS_MIX, SimulationConfig, simulate_tour, simulation_record
from geosigns.simulate.trajectory import ride_trajectory
from geosigns.simulate.writer import backdrop_order

HERE = Path(__file__).resolve().parent
SHARED = HERE.parents[1] / ".." / "shared" / "data"
RIDES = SHARED / "rides" / "simra"
MAPILLARY = SHARED / "mapillary" / "berlin-signs-237-240-241.geojson"
GTSDB = SHARED / "gtsdb"
MATCH_M = 15.0
THRESHOLDS = (0.0, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0)  # 1.0: every sign seen once dropped


@dataclass(frozen=True)
class Camera:
    """What the tours are rendered with: the defaults are every committed run's before session 25; a
    phone filming full HD with a wider lens (``--size 1920x1080 --hfov 70``) checks that nothing in the
    pipeline is tuned to them."""

    width_px: int = 1280
    height_px: int = 720
    hfov_deg: float = 60.0
    sign_sizes: tuple[float, ...] = (1.0,)  # on the catalogue's size

    def words(self) -> str:
        sizes = "" if self.sign_sizes == (1.0,) else ", signs of VwV-StVO size classes 1-3 at 1:3:1"
        return f"rendered {self.width_px}×{self.height_px}, {self.hfov_deg:g}° wide{sizes}"


def parse_size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` in pixels, e.g. 1920x1080."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give WIDTHxHEIGHT in pixels, e.g. 1920x1080") from None
    if width < 16 or height < 16:
        raise argparse.ArgumentTypeError(f"{text!r}: at least 16x16 px")
    return width, height


def busiest_start_s(ride: Path, frames: int, step_s: float = 20.0) -> float:
    """The start time (s into the ride) of the ``frames``-second stretch that passes the most Mapillary
    signs (within the simulator's reach): the first minutes of a ride often pass none, and a stretch
    without signs measures false signs only."""
    traj = ride_trajectory(ride)
    layout = gpd.read_file(MAPILLARY, engine="pyogrio")
    east, north = traj.frame.to_local(layout.geometry.x.to_numpy(), layout.geometry.y.to_numpy())
    reach_m = SimulationConfig().max_mapillary_offset_m
    pad_s = 10.0  # the simulator's padding at both ends, and some
    best, best_n = 0.0, -1
    for start in np.arange(0.0, max(0.0, traj.duration_s - frames - 2 * pad_s), step_s):
        keep = (traj.time_s >= start + pad_s) & (traj.time_s <= start + pad_s + frames)
        if keep.sum() < 2:
            continue
        dist, _ = cKDTree(np.column_stack([traj.east_m[keep], traj.north_m[keep]])).query(
            np.column_stack([east, north])
        )
        n = int(((dist <= reach_m) & (dist >= 1.0)).sum())
        if n > best_n:
            best, best_n = float(start), n
    return best


def tour_configs(
    frames: int,
    synthetic: int,
    backdrops: tuple[Path, ...] = (),
    pitch_deg: float = 0.0,
    camera: Camera | None = None,
    gps_burst_rate: float = 0.0,
) -> list[tuple[str, SimulationConfig]]:
    camera = camera or Camera()
    size: dict[str, Any] = {
        "gps_burst_rate": gps_burst_rate,
        "image_width_px": camera.width_px,
        "image_height_px": camera.height_px,
        "hfov_deg": camera.hfov_deg,
        "sign_sizes": camera.sign_sizes,
        "backdrops": backdrops,
        "camera_pitch_deg": pitch_deg,
    }
    out = [
        (f"synthetic-{s}", SimulationConfig(seed=100 + s, n_frames=frames, **size)) for s in range(synthetic)
    ]
    if RIDES.is_dir() and MAPILLARY.is_file():
        for ride in sorted(p for p in RIDES.iterdir() if p.is_file() and not p.suffix):
            start = busiest_start_s(ride, frames)
            cfg = SimulationConfig(
                seed=200, n_frames=frames, ride=ride, mapillary=MAPILLARY, ride_start_s=start, **size
            )
            out.append((f"ride-{ride.name}", cfg))
    else:
        print(f"note: {RIDES} or {MAPILLARY} missing: synthetic routes only", file=sys.stderr)
    return out


def _epoch_s(times: pd.Series) -> np.ndarray:
    stamps = pd.to_datetime(times, format="ISO8601", utc=True)
    return ((stamps - pd.Timestamp(0, tz="UTC")) / pd.Timedelta(seconds=1)).to_numpy(dtype=float)


def gps_floor_m(tour: Path, out: Path, files: list[str]) -> float:
    """Mean GPS error (the frames' positions vs the true track) over ``files``: one pass's floor."""
    frames = pd.read_csv(out / "frames.csv").set_index("file")
    track = pd.read_csv(tour / "truth_track.csv")
    t_track = _epoch_s(track["time"])
    origin = LocalFrame(float(track["lat"].median()), float(track["lon"].median()))
    east, north = origin.to_local(track["lon"].to_numpy(), track["lat"].to_numpy())
    seen = frames.loc[files]
    e_obs, n_obs = origin.to_local(seen["lon"].to_numpy(), seen["lat"].to_numpy())
    t = seen["time_s"].to_numpy(dtype=float)
    err = np.column_stack([e_obs - np.interp(t, t_track, east), n_obs - np.interp(t, t_track, north)])
    return float(np.hypot(*err.mean(axis=0)))


def match(truth: gpd.GeoDataFrame, signs: gpd.GeoDataFrame) -> list[tuple[int, int, float]]:
    """(truth row, sign row, distance) pairs of one main class within MATCH_M, one-to-one: as many pairs
    as can be, then the least total distance (an assignment; nearest-first could pair one true sign with
    the fused sign another needed, and leave both short)."""
    from scipy.optimize import linear_sum_assignment

    pairs = []
    main = signs["traffic_sign"].astype(str).str.split(",").str[0].to_numpy() if len(signs) else np.array([])
    for i, t in enumerate(truth.itertuples()):
        same = np.flatnonzero(main == t.traffic_sign)
        if len(same):
            d = geodesic_distance_m(
                t.geometry.y, t.geometry.x, signs.geometry.y.iloc[same], signs.geometry.x.iloc[same]
            )
            pairs += [
                (i, int(j), float(dj)) for j, dj in zip(same, np.atleast_1d(d), strict=True) if dj <= MATCH_M
            ]
    if not pairs:
        return []
    apart = 1e6  # a pair beyond MATCH_M or of another class: costs more than every allowed pair together
    cost = np.full((len(truth), len(signs)), apart)
    for i, j, d in pairs:
        cost[i, j] = d
    rows, cols = linear_sum_assignment(cost)
    return sorted(
        (int(i), int(j), float(cost[i, j])) for i, j in zip(rows, cols, strict=True) if cost[i, j] < apart
    )


def score(tour: Path, out: Path, min_single_view_score: float = 0.0) -> dict[str, Any]:
    truth_all = gpd.read_file(tour / "ground_truth.geojson")
    boxes = pd.read_csv(tour / "truth_detections.csv")
    visible = set(boxes["sign_id"])
    if truth_all.empty:  # no sign near this stretch of the route
        truth_all = gpd.GeoDataFrame(
            {"kind": [], "sign_id": [], "traffic_sign": []}, geometry=[], crs="EPSG:4326"
        )
    truth = truth_all.loc[(truth_all["kind"] == "main") & truth_all["sign_id"].isin(visible)].reset_index(
        drop=True
    )
    signs = gpd.read_file(out / "signs.geojson")
    if len(signs):
        weak = (signs["n_observations"] == 1) & (signs["score"] < min_single_view_score)
        signs = signs.loc[~weak].reset_index(drop=True)
    pairs = match(truth, signs)
    kept = set(pd.read_csv(out / "filter.csv").query("keep")["file"])
    seen_kept = set(boxes.loc[boxes["file"].isin(kept), "sign_id"])
    rows = []
    for i, j, d in pairs:
        files = boxes.loc[boxes["sign_id"] == truth.loc[i, "sign_id"], "file"].tolist()
        rows.append(
            {
                "error_m": d,
                "floor_m": gps_floor_m(tour, out, files),
                "accuracy_m": float(signs.loc[j, "accuracy_m"]),
            }
        )
    matched = pd.DataFrame(rows, columns=["error_m", "floor_m", "accuracy_m"])
    return {
        "true_signs": len(truth),
        "true_signs_in_kept_frames": int(sum(truth["sign_id"].isin(seen_kept))),
        "fused_signs": len(signs),
        "matched": len(pairs),
        "recall": round(len(pairs) / len(truth), 3) if len(truth) else None,
        "precision": round(len(pairs) / len(signs), 3) if len(signs) else None,
        "median_error_m": round(float(matched["error_m"].median()), 2) if len(matched) else None,
        "p90_error_m": round(float(matched["error_m"].quantile(0.9)), 2) if len(matched) else None,
        "median_floor_m": round(float(matched["floor_m"].median()), 2) if len(matched) else None,
        "in_accuracy_m": round(float((matched["error_m"] <= matched["accuracy_m"]).mean()), 3)
        if len(matched)
        else None,
        "per_sign": matched.round(3).to_dict(orient="list"),
    }


def sign_errors_m(tour: Path, out: Path) -> dict[str, float]:
    """The error of each visible true main sign a fused sign matched, by the true sign's id (what
    ``paired.py`` compares between two runs)."""
    _, visible, _, pairs = _pairs(tour, out)
    return {str(visible.loc[i, "sign_id"]): d for i, _, d in pairs}


def _pairs(
    tour: Path, out: Path
) -> tuple[gpd.GeoDataFrame, gpd.GeoDataFrame, gpd.GeoDataFrame, list[tuple[int, int, float]]]:
    """The tour's truth, its visible true main signs, its fused signs and their :func:`match` pairs."""
    truth = gpd.read_file(tour / "ground_truth.geojson")
    boxes = pd.read_csv(tour / "truth_detections.csv")
    signs = gpd.read_file(out / "signs.geojson")
    if truth.empty:  # no sign near this stretch of the route: the file has no columns
        return truth, truth, signs, []
    visible = truth.loc[(truth["kind"] == "main") & truth["sign_id"].isin(set(boxes["sign_id"]))]
    visible = visible.reset_index(drop=True)
    return truth, visible, signs, match(visible, signs)


def _matched(tour: Path, out: Path) -> tuple[gpd.GeoDataFrame, gpd.GeoDataFrame, set[int]]:
    """The tour's truth, its fused signs and the rows of those that matched a visible true main sign."""
    truth, _, signs, pairs = _pairs(tour, out)
    return truth, signs, {j for _, j, _ in pairs}


def false_sign_photos(tour: Path, out: Path, cfg: SimulationConfig) -> dict[str, int]:
    """The unmatched fused signs by the backdrop photo(s) their frames show (one false box on one photo
    recurs wherever the photo does)."""
    if not cfg.backdrops:
        return {}
    order = backdrop_order(cfg)
    index = {f: k for k, f in enumerate(pd.read_csv(tour / "frames.csv")["file"])}
    _, signs, matched = _matched(tour, out)
    counts: dict[str, int] = {}
    for j, sign in signs.iterrows():
        if j not in matched:
            photos = sorted({order[index[f] % len(order)].name for f in sign["frames"] if f in index})
            counts["+".join(photos)] = counts.get("+".join(photos), 0) + 1
    return counts


def false_signs(tour: Path, out: Path) -> dict[str, int]:
    """The unmatched fused signs by what the nearest true sign (any kind, within 2 × MATCH_M) is: the
    pictogram of a composite sign found as its part class (239 in 240), a composite sign on its part
    (244.1 on a 237), the same class (a duplicate, or too far off), another class, or nothing near."""
    from geosigns.catalogue import load_catalogue

    parts = {s.code: set(s.parts) for s in load_catalogue().signs}
    truth, signs, matched = _matched(tour, out)
    kinds = {"part of a nearby sign": 0, "composite on its part": 0, "same class": 0, "other class": 0}
    kinds["nothing near"] = 0
    kinds["seen in one frame"] = 0
    for j, sign in signs.iterrows():
        if j in matched:
            continue
        kinds["seen in one frame"] += int(sign["n_observations"] == 1)
        code = str(sign["traffic_sign"]).split(",")[0]
        if truth.empty:
            kinds["nothing near"] += 1
            continue
        d = np.atleast_1d(
            geodesic_distance_m(sign.geometry.y, sign.geometry.x, truth.geometry.y, truth.geometry.x)
        )
        k = int(np.argmin(d))
        near = str(truth["traffic_sign"].iloc[k])
        if d[k] > 2 * MATCH_M:
            kinds["nothing near"] += 1
        elif code in parts.get(near, set()):
            kinds["part of a nearby sign"] += 1
        elif near in parts.get(code, set()):
            kinds["composite on its part"] += 1
        elif near == code:
            kinds["same class"] += 1
        else:
            kinds["other class"] += 1
    return kinds


def process_tour(tour: Path, out: Path, model: Path | None = None) -> tuple[dict[str, Any], float]:
    """``geosigns process`` in a new process, as a user runs it: (the tour's reports, wall time)."""
    started = time.perf_counter()
    chosen = ["--model", str(model)] if model is not None else []
    run = subprocess.run(
        ["geosigns", "-q", "process", str(tour), "-o", str(out), "--format", "json", *chosen],
        capture_output=True,
        text=True,
    )
    wall_s = time.perf_counter() - started
    if run.returncode != 0:
        raise SystemExit(f"geosigns process {tour} failed:\n{run.stderr}")
    (out / "process_wall_s.txt").write_text(f"{wall_s:.1f}\n")
    (out / "stages_wall_s.txt").write_text(
        f"{_stages_wall_s(_reports(out)):.1f}\n"
    )  # --relocalize rewrites reports
    return json.loads(run.stdout)["tours"][tour.name], wall_s


def processed(tour: Path, out: Path, cfg: SimulationConfig) -> bool:
    """A --keep folder already holds this tour, simulated from ``cfg`` (or its 290-frame cut) and processed
    to the end: an interrupted or extended run goes on from there."""
    return simulated(tour, cfg) and (out / "process_wall_s.txt").exists()


def simulated(tour: Path, cfg: SimulationConfig) -> bool:
    """The folder holds this tour, simulated from ``cfg`` (or its 290-frame cut): e.g. a copy of a --keep
    folder's tours without their outputs, to process with another --model."""
    record = tour / "simulation.json"
    if not record.exists():
        return False
    wanted = json.loads(json.dumps(simulation_record(cfg), default=str))
    default = json.loads(json.dumps(simulation_record(SimulationConfig()), default=str))
    # a setting newer than the record was at its default then
    written = {**{k: default[k] for k in wanted.keys() - {"n_frames"}}, **json.loads(record.read_text())}
    return {k: v for k, v in written.items() if k != "n_frames"} == {
        k: v for k, v in wanted.items() if k != "n_frames"
    }


def relocalize(tour: Path, out: Path, settings: dict[str, str] | None = None) -> None:
    """``geosigns localize`` on a processed tour's detections, replacing its observations and signs;
    ``settings`` (``[localize]`` keys, TOML values) go into the tour's tour.toml for that run only."""
    toml = tour / "tour.toml"
    original = toml.read_text(encoding="utf-8") if toml.exists() else None
    if settings:
        extra = "".join(f"{key} = {value}\n" for key, value in settings.items())
        toml.write_text((original or "") + f"\n[localize]\n{extra}", encoding="utf-8")
    cmd = ["geosigns", "-q", "localize", str(tour), "--detections", str(out / "detections.csv")]
    try:
        run = subprocess.run([*cmd, "-o", str(out), "--force"], capture_output=True, text=True)
    finally:
        if settings and original is not None:
            toml.write_text(original, encoding="utf-8")
        elif settings:
            toml.unlink()
    if run.returncode != 0:
        raise SystemExit(f"geosigns localize {tour} failed:\n{run.stderr}")


def _reports(out: Path) -> dict[str, Any]:
    return {p.stem: json.loads(p.read_text()) for p in (out / "reports").glob("*.json")}


def _stages_wall_s(reports: dict[str, Any]) -> float:
    return sum(float(r.get("wall_s", 0.0)) for r in reports.values())


def _process_stages_wall_s(out: Path, reports: dict[str, Any]) -> float | None:
    """The stages' wall time of the ``process`` run; None where --relocalize replaced the detect report
    of a folder kept before stages_wall_s.txt was written (its detection time is gone)."""
    kept = out / "stages_wall_s.txt"
    if kept.exists():
        return float(kept.read_text())
    return None if "source" in reports["detect"] else round(_stages_wall_s(reports), 1)


def entry(name: str, tour: Path, out: Path, cfg: SimulationConfig) -> dict[str, Any]:
    """One tour's row, from its folders (``process`` has run)."""
    reports = _reports(out)
    wall = out / "process_wall_s.txt"
    return {
        "tour": name,
        "frames": reports["ingest"]["frames"],
        "kept_frames": reports["filter"]["kept"],
        "filter": {k: reports["filter"][k] for k in ("mode", "cues") if k in reports["filter"]},
        "process_wall_s": float(wall.read_text()) if wall.exists() else None,
        "stages_wall_s": _process_stages_wall_s(out, reports),
        "detections": reports["detect"]["detections"],
        "signs_of_another_size_class": reports["localize"].get("signs_of_another_size_class"),
        "signs_at_implausible_height": reports["localize"].get("signs_at_implausible_height"),
        "camera_pitch_deg": {
            "simulated": cfg.camera_pitch_deg,
            "measured": reports["localize"].get("camera_pitch_deg"),
        },
        **score(tour, out),
        "false_signs": false_signs(tour, out),
        "false_sign_photos": false_sign_photos(tour, out, cfg),
        "by_min_single_view_score": {
            str(t): {k: v for k, v in score(tour, out, t).items() if k != "per_sign"} for t in THRESHOLDS
        },
    }


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--synthetic", type=int, default=2, help="synthetic routes besides the real rides")
    parser.add_argument("--out", type=Path, default=HERE)
    parser.add_argument(
        "--keep",
        type=Path,
        help="keep the tours and their outputs in this folder (tours it holds already processed are reused)",
    )
    parser.add_argument("--model", type=Path, help="detector model (default: the shipped one)")
    parser.add_argument(
        "--pitch", type=float, default=0.0, help="the simulated camera's tilt, degrees up (default: level)"
    )
    parser.add_argument(
        "--size", type=parse_size, default=(1280, 720), help="WIDTHxHEIGHT of the frames (default 1280x720)"
    )
    parser.add_argument("--hfov", type=float, default=60.0, help="the camera's horizontal angle of view (60)")
    parser.add_argument(
        "--sign-sizes",
        choices=("catalogue", "classes"),
        default="catalogue",
        help="every sign the catalogue's size (default), or VwV-StVO size classes 1-3 at 1:3:1",
    )
    parser.add_argument(
        "--gps-bursts",
        type=float,
        default=0.0,
        metavar="RATE",
        help="multipath bursts in the GPS: the share of fixes from which 8 s of fixes sit 15 m off "
        "(default 0: none; the simulator's single-fix outliers either way)",
    )
    parser.add_argument(
        "--backdrop",
        choices=("photos", "drawn"),
        default="photos",
        help="behind the posts: GTSDB street photos 500-599 without a catalogue sign (default), or the "
        "simulator's drawn façades and road",
    )
    parser.add_argument(
        "--relocalize",
        action="store_true",
        help="with --rescore: map the kept detections again first (`geosigns localize --force`, today's "
        "defaults), e.g. after a localize change",
    )
    parser.add_argument(
        "--rescore", type=Path, help="score the tours a --keep run left in this folder again (no processing)"
    )
    parser.add_argument(
        "--localize",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="with --relocalize: a [localize] setting for that run (TOML value, e.g. other_size_share=0); "
        "repeatable",
    )
    args = parser.parse_args()
    backdrops: tuple[Path, ...] = ()
    if args.backdrop == "photos" and not (GTSDB / "gt.txt").is_file():
        print(f"note: {GTSDB} missing: the simulator's drawn scenery, not street photos", file=sys.stderr)
        args.backdrop = "drawn"
    if args.backdrop == "photos":  # the shipped model trained on GTSDB 0-399, was validated on 400-499
        from geosigns.train.default_model import SharedData, street_photos

        backdrops = street_photos(SharedData(SHARED.parent))
    if args.localize and not args.relocalize:
        parser.error("--localize needs --rescore DIR --relocalize")
    if any("=" not in item for item in args.localize):
        parser.error("--localize takes KEY=VALUE, e.g. other_size_share=0")
    if not 1.0 <= args.hfov <= 170.0:
        parser.error("--hfov must be between 1 and 170 degrees")
    if not 0.0 <= args.gps_bursts <= 1.0:
        parser.error("--gps-bursts must be between 0 and 1")
    sizes = SIZE_CLASS_MIX if args.sign_sizes == "classes" else (1.0,)
    camera = Camera(args.size[0], args.size[1], args.hfov, sizes)
    tours: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.rescore or args.keep or Path(tmp)
        configs = tour_configs(args.frames, args.synthetic, backdrops, args.pitch, camera, args.gps_bursts)
        for name, cfg in configs:
            tour, out = work / name, work / f"{name}-out"
            if args.rescore is None and processed(tour, out, cfg):
                print(f"note: {name} was simulated and processed in {work} already: reused", file=sys.stderr)
            elif args.rescore is None:
                if simulated(tour, cfg):
                    print(f"note: {name} was simulated in {work} already: processed", file=sys.stderr)
                else:
                    try:
                        simulate_tour(tour, cfg)
                    except GeosignsError as exc:  # a short real ride: as many frames as it lasts
                        print(f"note: {exc}; using 290 frames", file=sys.stderr)
                        cut = SimulationConfig(**{**cfg.__dict__, "n_frames": 290})
                        simulate_tour(tour, cut, force=True)
                process_tour(tour, out, args.model)
            elif not (out / "signs.geojson").exists():
                print(f"note: {out} has no signs.geojson: left out", file=sys.stderr)
                continue
            elif args.relocalize:
                relocalize(tour, out, dict(item.split("=", 1) for item in args.localize))
            tours.append(entry(name, tour, out, cfg))
            row = tours[-1]
            print(f"{name}: recall {row['recall']}, precision {row['precision']}", file=sys.stderr)
    result = {
        "command": "python benchmarks/tours/run.py " + " ".join(sys.argv[1:]),
        "git_revision": git_revision(),
        "backdrop": args.backdrop,
        "camera": dataclasses.asdict(camera),
        "gps_burst_rate": args.gps_bursts,
        "n_backdrops": len(backdrops),
        "tours": tours,
        "pooled": pooled(tours),
        "pooled_by_min_single_view_score": {
            str(t): pooled([t_["by_min_single_view_score"][str(t)] for t_ in tours]) for t in THRESHOLDS
        },
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / "results.md").write_text(markdown(result))
    print(markdown(result))
    return 0


def pooled(tours: list[dict[str, Any]]) -> dict[str, Any]:
    truth = sum(t["true_signs"] for t in tours)
    fused = sum(t["fused_signs"] for t in tours)
    matched = sum(t["matched"] for t in tours)
    signs = pd.concat([pd.DataFrame(t["per_sign"]) for t in tours if t.get("per_sign")] or [pd.DataFrame()])
    errors: dict[str, Any] = dict.fromkeys(
        (
            "median_error_m",
            "median_floor_m",
            "median_error_per_floor",
            "median_sign_error_per_floor",
            "in_accuracy_m",
        )
    )
    if len(signs):
        error, floor = float(signs["error_m"].median()), float(signs["floor_m"].median())
        errors = {
            "median_error_m": round(error, 2),
            "median_floor_m": round(floor, 2),
            "median_error_per_floor": round(error / floor, 2),
            # the median of each sign's own ratio: the ratio of the pooled medians above moves with which
            # tours have large GPS errors
            "median_sign_error_per_floor": round(float((signs["error_m"] / signs["floor_m"]).median()), 2),
            "in_accuracy_m": round(float((signs["error_m"] <= signs["accuracy_m"]).mean()), 3),
        }
    return {
        "true_signs": truth,
        "fused_signs": fused,
        "matched": matched,
        "recall": round(matched / truth, 3) if truth else None,
        "precision": round(matched / fused, 3) if fused else None,
        **errors,
    }


def _size_class_line(r: dict[str, Any]) -> list[str]:
    """How many fused signs localize placed at another size class than the catalogue's."""
    counts = [t.get("signs_of_another_size_class") for t in r["tours"]]
    if any(c is None for c in counts):
        return []
    fused = sum(t["fused_signs"] for t in r["tours"])
    sizes = tuple((r.get("camera") or {}).get("sign_sizes", (1.0,)))
    truth = "every simulated sign is the catalogue's size" if sizes == (1.0,) else f"simulated sizes {sizes}"
    return [
        f"Fused signs placed at another size class than the catalogue's (localize report; {truth}):"
        f" {sum(counts)} of {fused}.",
        "",
    ]


def _height_line(tours: list[dict[str, Any]]) -> list[str]:
    """What the height check dropped and the camera pitch each tour's signs measured (localize report)."""
    dropped = [t.get("signs_at_implausible_height") for t in tours]
    if any(d is None for d in dropped):
        return []
    measured = [next(iter((t["camera_pitch_deg"]["measured"] or {}).values()), None) for t in tours]
    known = [m for m in measured if m is not None]
    simulated = sorted({t["camera_pitch_deg"]["simulated"] for t in tours})
    spread = f"{min(known):+.2f}° to {max(known):+.2f}°" if known else "none"
    return [
        "Not mapped for a height no sign hangs at (`min_sign_height_m` / `max_sign_height_m`):"
        f" {sum(dropped)}."
        f" Camera pitch simulated {', '.join(f'{p:+.1f}°' for p in simulated)}, measured by localize"
        f" {spread} ({len(known)} of {len(tours)} tours had the signs to measure it).",
        "",
    ]


def _photo_line(tours: list[dict[str, Any]]) -> list[str]:
    """The unmatched fused signs of all tours by the backdrop photo their frames show."""
    counts: dict[str, int] = {}
    for t in tours:
        for photo, n in t.get("false_sign_photos", {}).items():
            counts[photo] = counts.get(photo, 0) + n
    if not counts:
        return []
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    return ["", "By the street photo their frames show: " + ", ".join(f"{p} {n}" for p, n in ranked) + "."]


def _backdrop_words(r: dict[str, Any]) -> str:
    if r.get("backdrop", "drawn") == "drawn":
        return "the posts in front of the simulator's drawn façades and road"
    return (
        f"the posts in front of {r['n_backdrops']} real street photos, GTSDB test frames 500–599 without a"
        " catalogue sign, one per frame"
    )


def _camera_words(r: dict[str, Any]) -> str:
    """The rendering of a run (runs before session 25 recorded none: every one was Camera())."""
    fields = r.get("camera") or {}
    return Camera(**{**fields, "sign_sizes": tuple(fields.get("sign_sizes", (1.0,)))}).words()


def _burst_line(r: dict[str, Any]) -> list[str]:
    rate = r.get("gps_burst_rate", 0.0)
    if not rate:
        return []
    return [
        f"The GPS has multipath bursts: from {rate:.1%} of the fixes on, 8 s of fixes sit 15 m off (besides"
        " the simulator's single-fix outliers); ingest shifts them back, and the floor is the mean error of"
        " the frames' positions after ingest.",
        "",
    ]


def markdown(r: dict[str, Any]) -> str:
    p = r["pooled"]
    lines = [
        "# End to end: fused signs per tour (`geosigns process`, "
        + ("the --model given" if "--model" in r["command"].split() else "shipped model")
        + (", [localize] as --localize sets" if "--localize" in r["command"].split() else ", defaults")
        + ")",
        "",
        f"`{r['command']}` at git {r['git_revision']}. Simulated tours ({_camera_words(r)}, along the real"
        " SimRa rides with Mapillary sign positions, and synthetic routes; "
        + _backdrop_words(r)
        + "); a true sign counts when it is in at least one frame; a fused sign matches a true main sign of"
        " the same class within 15 m.",
        "",
        *_burst_line(r),
        f"Pooled: recall **{p['recall']}** ({p['matched']} of {p['true_signs']}), "
        f"precision **{p['precision']}**"
        f" ({p['matched']} of {p['fused_signs']} fused signs); median error {p['median_error_m']} m vs GPS"
        f" floor {p['median_floor_m']} m (**{p['median_error_per_floor']}×**; the median of each sign's error"
        f" / its floor {p.get('median_sign_error_per_floor')}), {p['in_accuracy_m']} inside"
        " accuracy_m. Goals (issue #14): recall and precision ≥ 0.9, median ≤ 1.1 × floor.",
        "",
        *_size_class_line(r),
        *_height_line(r["tours"]),
        "| tour | frames | kept | true signs | in kept frames | fused | recall | precision | median err [m] |"
        " floor [m] | in accuracy_m | process [s] | stages [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t in r["tours"]:
        lines.append(
            f"| {t['tour']} | {t['frames']} | {t['kept_frames']} | {t['true_signs']} |"
            f" {t['true_signs_in_kept_frames']} | {t['fused_signs']} | {t['recall']} | {t['precision']} |"
            f" {t['median_error_m']} | {t['median_floor_m']} |"
            f" {t['in_accuracy_m']} | {t['process_wall_s']} | {t['stages_wall_s']} |"
        )
    if any(t["stages_wall_s"] is None for t in r["tours"]):
        lines += [
            "",
            "`stages [s]` None: the folder was kept before run.py recorded the stages' time of `process`, and"
            " --relocalize replaced its detect report (`process [s]` is that run's wall time).",
        ]
    kinds = list(r["tours"][0]["false_signs"]) if r["tours"] else []
    lines += [
        "",
        "Unmatched fused signs by the nearest true sign (any kind, within 30 m; `false_signs`):",
        "",
        "| tour | " + " | ".join(kinds) + " |",
        "|---" * (1 + len(kinds)) + "|",
    ]
    for t in r["tours"]:
        lines.append(f"| {t['tour']} | " + " | ".join(str(t["false_signs"][k]) for k in kinds) + " |")
    lines += _photo_line(r["tours"])
    lines += [
        "",
        "`[localize] min_single_view_score` (signs seen in one frame below it are not mapped), pooled:",
        "",
    ]
    lines += ["| threshold | fused | recall | precision |", "|---|---|---|---|"]
    for t, q in r["pooled_by_min_single_view_score"].items():
        lines.append(f"| {t} | {q['fused_signs']} | {q['recall']} | {q['precision']} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
