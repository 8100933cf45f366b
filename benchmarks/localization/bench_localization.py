"""Localization accuracy on simulated tours (issue 5, part 7; paper VI-E and Fig. 10).

Simulated tours (``geosigns.simulate``, no rendering) with Gauss–Markov GPS error (3 m RMS,
τ = 30 s, 1.5 % outlier fixes) are read back through ``geosigns.ingest.load_tour`` — so positions and
headings are what the pipeline would see — and localized from their *true* boxes
(``truth_detections.csv``), which measures localization alone. Each true box is tied to the sign panel
it shows by projecting it from the true camera pose (``truth_track.csv``); that link gives exact errors
and the **GPS floor** of each sign: the length of the mean observed-minus-true camera position over the
frames that saw it, which no single pass can beat.

Reported: median / p90 error for single view (the paper's formulas and the exact pinhole ones), single
view + GPS filter, and fused signs; the share of signs inside their ``accuracy_m``; recall, duplicates
and plate merging; and N passes of one route (same trajectory and signs, independent GPS noise) fused
together against floor/√N. Needs no data from ``../shared``.

    python benchmarks/localization/bench_localization.py            # writes results.json, README.md, *.png
    python benchmarks/localization/bench_localization.py --quick    # 2 small tours, a smoke test
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import geopandas as gpd
import matplotlib
import numpy as np
import pandas as pd

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from geosigns.catalogue import Catalogue, load_catalogue
from geosigns.config import LocalizeConfig
from geosigns.geometry import LocalFrame
from geosigns.ingest import load_tour
from geosigns.localize import fuse, project_tour
from geosigns.localize.project import geodesic_distance_m, project_detections
from geosigns.provenance import git_revision
from geosigns.records import Tour
from geosigns.simulate import SimulationConfig, simulate_tour
from geosigns.simulate.sensors import simulate_gps
from geosigns.simulate.trajectory import Trajectory

HERE = Path(__file__).resolve().parent
KEY = ["file", "class", "x1", "y1"]  # identifies a true box through projection


def quantiles(errors: np.ndarray) -> dict[str, float]:
    errors = np.asarray(errors, dtype=float)
    return {
        "n": len(errors),
        "median_m": round(float(np.median(errors)), 3) if len(errors) else float("nan"),
        "p90_m": round(float(np.quantile(errors, 0.9)), 3) if len(errors) else float("nan"),
        "mean_m": round(float(np.mean(errors)), 3) if len(errors) else float("nan"),
    }


@dataclasses.dataclass
class SimTour:
    tour: Tour
    truth: gpd.GeoDataFrame  # one row per panel
    boxes: pd.DataFrame  # true boxes + panel index + frame GPS error
    root: Path


def link_boxes(tour_dir: Path, tour: Tour, truth: gpd.GeoDataFrame, catalogue: Catalogue) -> pd.DataFrame:
    """True boxes with the panel each shows (``panel``) and the GPS error vector of their frame."""
    boxes = pd.read_csv(tour_dir / "truth_detections.csv", dtype={"file": str, "class": str})
    track = pd.read_csv(tour_dir / "truth_track.csv")
    true_frames = tour.frames[["file", "time_s", "gps_accuracy_m"]].merge(
        track[["file", "lat", "lon", "heading_deg"]], on="file"
    )
    exact = project_detections(true_frames, boxes, catalogue, tour.camera)
    panel = np.full(len(exact), -1)
    for code in exact["traffic_sign"].unique():
        rows = np.flatnonzero(exact["traffic_sign"].to_numpy() == code)
        cand = np.flatnonzero(truth["traffic_sign"].to_numpy() == code)
        d = geodesic_distance_m(
            exact.geometry.y.to_numpy()[rows, None],
            exact.geometry.x.to_numpy()[rows, None],
            truth.geometry.y.to_numpy()[None, cand],
            truth.geometry.x.to_numpy()[None, cand],
        )
        panel[rows] = cand[np.argmin(d, axis=1)]
    exact["panel"] = panel
    observed = tour.frames.set_index("file")
    truth_pos = track.set_index("file")
    f = exact["file"]
    # GPS error of the frame as (east, north) metres, from the observed minus the true position
    lat0 = np.radians(truth_pos.loc[f, "lat"].to_numpy())
    exact["gps_err_e_m"] = (
        (observed.loc[f, "lon"].to_numpy() - truth_pos.loc[f, "lon"].to_numpy()) * 111_320.0 * np.cos(lat0)
    )
    exact["gps_err_n_m"] = (
        observed.loc[f, "lat"].to_numpy() - truth_pos.loc[f, "lat"].to_numpy()
    ) * 110_574.0
    exact = exact.rename(columns={"traffic_sign": "class"})
    return pd.DataFrame(exact[[*KEY, "panel", "gps_err_e_m", "gps_err_n_m"]])


def make_tour(root: Path, seed: int, n_frames: int, catalogue: Catalogue, **simulation: Any) -> SimTour:
    out = root / f"seed{seed}{'-' if simulation else ''}{'-'.join(map(str, simulation.values()))}"
    simulate_tour(out, SimulationConfig(seed=seed, n_frames=n_frames, render=False, **simulation), force=True)
    tour = load_tour(out)
    truth = gpd.read_file(out / "ground_truth.geojson")
    return SimTour(tour, truth, link_boxes(out, tour, truth, catalogue), out)


def _epoch_s(times: pd.Series) -> np.ndarray:
    stamps = pd.to_datetime(times, format="ISO8601", utc=True)
    return ((stamps - pd.Timestamp(0, tz="UTC")) / pd.Timedelta(seconds=1)).to_numpy(dtype=float)


def renoise(sim: SimTour, seed: int, dest: Path, catalogue: Catalogue) -> SimTour:
    """The same route and signs with independent GPS noise (a new pass), via the simulator's GPS model."""
    shutil.copytree(sim.root, dest, dirs_exist_ok=True)
    track = pd.read_csv(sim.root / "truth_track.csv")
    gps = pd.read_csv(sim.root / "gps.csv")
    frame = LocalFrame(float(track["lat"].median()), float(track["lon"].median()))
    t_track, t_gps = _epoch_s(track["time"]), _epoch_s(gps["time"])
    t0 = t_track[0] - 10.0
    east, north = frame.to_local(track["lon"].to_numpy(), track["lat"].to_numpy())
    dense_t = np.arange(0.0, t_track[-1] - t0 + 10.0, 0.1)
    from scipy.interpolate import CubicSpline

    spline_e, spline_n = CubicSpline(t_track - t0, east), CubicSpline(t_track - t0, north)
    traj = Trajectory(frame, dense_t, spline_e(dense_t), spline_n(dense_t))
    table = simulate_gps(traj, t_gps - t0, SimulationConfig(seed=seed), np.random.default_rng(seed))[0]
    table.insert(0, "time", gps["time"])
    table.to_csv(dest / "gps.csv", index=False)
    tour = load_tour(dest)
    return SimTour(tour, sim.truth, link_boxes(dest, tour, sim.truth, catalogue), dest)


def evaluate(
    sims: list[SimTour], catalogue: Catalogue, cfg: LocalizeConfig, same_route: bool = False
) -> tuple[dict[str, Any], pd.DataFrame, pd.DataFrame]:
    """Errors of single view (both projections, with/without GPS filter) and of fused signs."""
    unfiltered = dataclasses.replace(cfg, gps_filter=False)
    single_rows, fused_obs, tours = [], [], []
    for k, sim in enumerate(sims):
        dets = pd.read_csv(sim.root / "truth_detections.csv", dtype={"file": str, "class": str})
        threshold = float(sim.tour.frames["gps_accuracy_m"].mean())
        for projection in ("paper", "pinhole"):
            obs = project_tour(
                sim.tour, dets, catalogue, dataclasses.replace(unfiltered, projection=projection)
            )
            obs = obs.rename(columns={"traffic_sign": "class"}).merge(sim.boxes, on=KEY, how="inner")
            t = sim.truth.iloc[obs["panel"].to_numpy()]
            err = geodesic_distance_m(obs.geometry.y, obs.geometry.x, t.geometry.y, t.geometry.x)
            single_rows.append(
                pd.DataFrame(
                    {
                        "projection": projection,
                        "error_m": err,
                        "distance_m": obs["distance_m"],
                        "gps_accuracy_m": obs["gps_accuracy_m"],
                        "passes_filter": obs["gps_accuracy_m"] <= threshold,
                    }
                )
            )
        obs = project_tour(sim.tour, dets, catalogue, cfg).assign(tour=f"tour{k}")
        obs = obs.rename(columns={"traffic_sign": "class"}).merge(sim.boxes, on=KEY, how="inner")
        obs["panel"] = obs["panel"] + 100_000 * k
        fused_obs.append(obs.rename(columns={"class": "traffic_sign"}))
        tours.append(sim)
    single = pd.concat(single_rows, ignore_index=True)
    obs_all = gpd.GeoDataFrame(pd.concat(fused_obs, ignore_index=True), crs="EPSG:4326")
    per_sign = fused_errors(obs_all, sims, catalogue, cfg, same_route)
    result = {
        "single_view_paper": quantiles(single.loc[single.projection == "paper", "error_m"]),
        "single_view_paper_gps_filter": quantiles(
            single.loc[(single.projection == "paper") & single.passes_filter, "error_m"]
        ),
        "single_view_pinhole": quantiles(single.loc[single.projection == "pinhole", "error_m"]),
        "single_view_pinhole_gps_filter": quantiles(
            single.loc[(single.projection == "pinhole") & single.passes_filter, "error_m"]
        ),
    }
    result.update(summarize_fused(per_sign))
    return result, single, per_sign


def fused_errors(
    obs: gpd.GeoDataFrame, sims: list[SimTour], catalogue: Catalogue, cfg: LocalizeConfig, same_route: bool
) -> pd.DataFrame:
    """Per true main sign seen at least once: the fused sign that holds most of its sightings."""
    obs_out, signs = fuse(obs.drop(columns=["panel", "gps_err_e_m", "gps_err_n_m"]), catalogue, cfg)
    obs_out["panel"] = obs["panel"].to_numpy()
    rows = []
    truth = pd.concat(
        [s.truth.assign(panel=np.arange(len(s.truth)) + 100_000 * k) for k, s in enumerate(sims)],
        ignore_index=True,
    )
    # multi-pass: the same physical sign appears once per pass; key it by its position in the first tour
    truth["physical"] = truth["panel"] % 100_000 if same_route else truth["panel"]
    obs_out["physical"] = truth.set_index("panel").loc[obs_out["panel"], "physical"].to_numpy()
    boxes = pd.concat(
        [s.boxes.assign(panel=s.boxes["panel"] + 100_000 * k) for k, s in enumerate(sims)], ignore_index=True
    )
    boxes["physical"] = truth.set_index("panel").loc[boxes["panel"], "physical"].to_numpy()
    sign_of_physical = obs_out.groupby("physical")["sign_id"].agg(lambda v: v.value_counts().index[0])
    signs_per_physical = obs_out.groupby("physical")["sign_id"].nunique()
    mains = truth.loc[truth["kind"] == "main"].drop_duplicates("physical")
    seen = set(boxes["physical"])
    for t in mains.itertuples():
        if t.physical not in seen:
            continue
        err_e, err_n = boxes.loc[boxes["physical"] == t.physical, ["gps_err_e_m", "gps_err_n_m"]].mean()
        floor = float(np.hypot(err_e, err_n))
        if t.physical not in sign_of_physical.index:  # every sighting dropped (GPS filter, distance cut)
            rows.append({"physical": t.physical, "found": False, "floor_m": floor})
            continue
        sign = signs.loc[signs["sign_id"] == sign_of_physical[t.physical]].iloc[0]
        err = geodesic_distance_m(t.geometry.y, t.geometry.x, sign.geometry.y, sign.geometry.x).item()
        rows.append(
            {
                "physical": t.physical,
                "found": True,
                "floor_m": floor,
                "error_m": float(err),
                "accuracy_m": float(sign["accuracy_m"]),
                "n_observations": int(sign["n_observations"]),
                "n_passes": int(sign["n_passes"]),
                "split": int(signs_per_physical[t.physical]) > 1,
                "traffic_sign_ok": sign["traffic_sign"] == t.post_traffic_sign,
                "class_ok": sign["traffic_sign"].split(",")[0] == t.traffic_sign,
            }
        )
    per_sign = pd.DataFrame(rows)
    on_main = obs_out.loc[obs_out["physical"].isin(mains["physical"])]
    merged = on_main.groupby("sign_id")["physical"].nunique()
    per_sign.attrs["n_signs"] = len(signs)
    per_sign.attrs["n_merged"] = int((merged > 1).sum())
    return per_sign


def summarize_fused(per_sign: pd.DataFrame) -> dict[str, Any]:
    found = per_sign.loc[per_sign["found"]]
    return {
        "fused": quantiles(found["error_m"]),
        "gps_floor": quantiles(per_sign["floor_m"]),
        "gps_floor_of_found": quantiles(found["floor_m"]),
        "inside_accuracy_share": round(float((found["error_m"] <= found["accuracy_m"]).mean()), 3),
        "median_accuracy_m": round(float(found["accuracy_m"].median()), 3),
        "recall": round(float(per_sign["found"].mean()), 3),
        "split_share": round(float(found["split"].mean()), 3),
        "n_fused_signs": per_sign.attrs["n_signs"],
        "n_fused_signs_holding_two_true_signs": per_sign.attrs["n_merged"],
        "traffic_sign_exact_share": round(float(found["traffic_sign_ok"].mean()), 3),
        "main_class_share": round(float(found["class_ok"].mean()), 3),
        "median_n_observations": float(found["n_observations"].median()),
    }


def plot_fig10(single: pd.DataFrame, path: Path) -> None:
    """Paper Fig. 10: single-view error against GPS accuracy (a) and against distance (b)."""
    data = single.loc[single["projection"] == "pinhole"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, col, edges, label in (
        (axes[0], "gps_accuracy_m", np.arange(0.0, 9.0, 1.0), "GPS accuracy reported [m]"),
        (axes[1], "distance_m", np.arange(0.0, 45.0, 5.0), "distance camera → sign [m]"),
    ):
        bins = pd.cut(data[col], [*edges, np.inf], right=False)
        groups = [g["error_m"].to_numpy() for _, g in data.groupby(bins, observed=False)]
        keep = [i for i, g in enumerate(groups) if len(g) >= 5]
        ax.scatter(data[col], data["error_m"], s=3, alpha=0.25, color="tab:orange", rasterized=True)
        ax.boxplot(
            [groups[i] for i in keep],
            positions=[edges[i] + (edges[1] - edges[0]) / 2 for i in keep],
            widths=(edges[1] - edges[0]) * 0.6,
            whis=(10, 90),
            showfliers=False,
            medianprops={"color": "black"},
            boxprops={"color": "tab:blue"},
            manage_ticks=False,
        )
        ax.set_xlabel(label)
        ax.set_ylim(0, 15)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("single-view error [m]")
    axes[0].set_title("(a) error vs GPS accuracy")
    axes[1].set_title("(b) error vs distance")
    fig.suptitle(
        "Single-view localization from true boxes, simulated tours (boxes: quartiles, whiskers p10/p90)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_passes(rows: list[dict[str, Any]], path: Path) -> None:
    n = np.array([r["passes"] for r in rows])
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.plot(n, [r["fused"]["median_m"] for r in rows], "o-", label="fused, median error")
    ax.plot(n, [r["fused"]["p90_m"] for r in rows], "s--", label="fused, p90 error")
    floor1 = rows[0]["gps_floor"]["median_m"]
    ax.plot(n, floor1 / np.sqrt(n), "k:", label="single-pass floor median / √N")
    ax.plot(n, [r["median_accuracy_m"] for r in rows], "^-", color="tab:green", label="median accuracy_m")
    ax.set_xlabel("passes of the same route fused (N)")
    ax.set_ylabel("metres")
    ax.set_xticks(n)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=10, help="independent simulated tours")
    parser.add_argument("--first-seed", type=int, default=0, help="seeds are first-seed, first-seed + 1, ...")
    parser.add_argument("--frames", type=int, default=600, help="frames per tour (1 fps)")
    parser.add_argument("--passes", type=int, default=8, help="max passes of one route fused together")
    parser.add_argument("--pass-seeds", type=int, default=4, help="routes used for the passes experiment")
    parser.add_argument("--out", type=Path, default=HERE)
    parser.add_argument("--quick", action="store_true", help="2 tours of 200 frames, 3 passes")
    parser.add_argument(
        "--markdown-only", action="store_true", help="rewrite README.md from the results.json in --out"
    )
    args = parser.parse_args()
    if args.markdown_only:
        result = json.loads((args.out / "results.json").read_text(encoding="utf-8"))
        (args.out / "README.md").write_text(markdown(result), encoding="utf-8")
        return 0
    if args.quick:
        args.seeds, args.frames, args.passes, args.pass_seeds = 2, 200, 3, 1
    catalogue = load_catalogue()
    cfg = LocalizeConfig()
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="geosigns-bench-loc-") as tmp:
        root = Path(tmp)
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        sims = [make_tour(root, seed, args.frames, catalogue) for seed in seeds]
        result, single, _ = evaluate(sims, catalogue, cfg)
        with_filter, _, _ = evaluate(sims, catalogue, dataclasses.replace(cfg, gps_filter=True))
        result["fused_with_gps_filter"] = {
            k: with_filter[k] for k in ("fused", "gps_floor_of_found", "inside_accuracy_share", "recall")
        }
        # exact GPS: what the fused signs still miss by is the error no frame or pass averages away
        exact = [
            make_tour(root, seed, args.frames, catalogue, gps_sigma_m=0.05, gps_outlier_rate=0.0)
            for seed in seeds
        ]
        found = evaluate(exact, catalogue, cfg)[2].query("found")
        result["exact_gps"] = {
            "fused": quantiles(found["error_m"]),
            "rms_per_axis_m": round(float(np.sqrt(np.mean(found["error_m"] ** 2) / 2.0)), 3),
            "inside_accuracy_share": round(float((found["error_m"] <= found["accuracy_m"]).mean()), 3),
        }
        routes = [
            [sims[r]]
            + [
                renoise(sims[r], 1000 * (r + 1) + p, root / f"seed{r}-pass{p}", catalogue)
                for p in range(1, args.passes)
            ]
            for r in range(args.pass_seeds)
        ]
        passes_rows = []
        for n_passes in range(1, args.passes + 1):
            per_route = [evaluate(runs[:n_passes], catalogue, cfg, same_route=True)[2] for runs in routes]
            merged = pd.concat(per_route, ignore_index=True)
            merged.attrs = {
                "n_signs": sum(p.attrs["n_signs"] for p in per_route),
                "n_merged": sum(p.attrs["n_merged"] for p in per_route),
            }
            passes_rows.append({"passes": n_passes, **summarize_fused(merged)})
    result["passes_same_route"] = passes_rows
    floor, fused_q = result["gps_floor_of_found"], result["fused"]
    result["goals"] = {
        "fused_median_over_floor_median": round(fused_q["median_m"] / floor["median_m"], 3),
        "fused_p90_over_floor_p90": round(fused_q["p90_m"] / floor["p90_m"], 3),
        "median_goal_met": fused_q["median_m"] <= 1.1 * floor["median_m"],
        "p90_goal_met": fused_q["p90_m"] <= 1.25 * floor["p90_m"],
        "accuracy_calibrated": 0.60 <= result["inside_accuracy_share"] <= 0.75,
    }
    result["setup"] = {
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "git_revision": git_revision(),
        "seeds": args.seeds,
        "first_seed": args.first_seed,
        "frames_per_tour": args.frames,
        "simulation": "geosigns.simulate defaults (synthetic route, GPS 3 m RMS, τ 30 s, no images)",
        "detections": "truth_detections.csv (true boxes)",
        "localize_config": dataclasses.asdict(cfg),
        "wall_s": round(time.perf_counter() - started, 1),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    plot_fig10(single, args.out / "fig10_single_view_error.png")
    plot_passes(passes_rows, args.out / "passes.png")
    (args.out / "README.md").write_text(markdown(result), encoding="utf-8")
    print(markdown(result))
    return 0


def _met(ok: bool) -> str:
    return "met" if ok else "**missed**"


def markdown(r: dict[str, Any]) -> str:
    def row(name: str, q: dict[str, float]) -> str:
        return f"| {name} | {q['n']} | {q['median_m']:.2f} | {q['p90_m']:.2f} |"

    s, g, wf = r["setup"], r["goals"], r["fused_with_gps_filter"]
    lines = [
        "# Localization benchmark (simulated tours, true boxes)",
        "",
        f"`python benchmarks/localization/{s['command']}` at git {s['git_revision']}: {s['seeds']} tours of "
        f"{s['frames_per_tour']} frames, {s['simulation']}; detections = {s['detections']}.",
        "",
        "| estimate | n | median error [m] | p90 error [m] |",
        "|---|---|---|---|",
        row("single view, paper formulas", r["single_view_paper"]),
        row("single view, paper formulas + GPS filter", r["single_view_paper_gps_filter"]),
        row("single view, pinhole (default)", r["single_view_pinhole"]),
        row("single view, pinhole + GPS filter", r["single_view_pinhole_gps_filter"]),
        row("**fused signs** (default, GPS filter off)", r["fused"]),
        row("GPS floor of the same signs", r["gps_floor_of_found"]),
        row("fused signs, GPS filter on", r["fused_with_gps_filter"]["fused"]),
        row(
            "GPS floor of the signs found with the filter on",
            r["fused_with_gps_filter"]["gps_floor_of_found"],
        ),
        "",
        "Paper (real rides, detector boxes): single view 6.76 m median, 5.95 m with the GPS filter.",
        "",
        f"- fused median / floor median = {g['fused_median_over_floor_median']} (goal ≤ 1.1: "
        f"{_met(g['median_goal_met'])}); fused p90 / floor p90 = {g['fused_p90_over_floor_p90']} "
        f"(goal ≤ 1.25: {_met(g['p90_goal_met'])})",
        f"- signs inside their accuracy_m: {r['inside_accuracy_share']:.0%} (goal 60–75 %: "
        f"{_met(g['accuracy_calibrated'])}); median accuracy_m {r['median_accuracy_m']:.2f} m; "
        f"with the GPS filter {wf['inside_accuracy_share']:.0%}",
        f"- recall of true main signs seen at least once: {r['recall']:.1%} (GPS filter off), "
        f"{wf['recall']:.1%} (on); signs split over several fused signs: {r['split_share']:.1%}; "
        f"fused signs holding two true signs: {r['n_fused_signs_holding_two_true_signs']} "
        f"of {r['n_fused_signs']}",
        f"- traffic_sign exactly as on the post (main + plates): {r['traffic_sign_exact_share']:.1%}; "
        f"main class right: {r['main_class_share']:.1%}; median sightings per sign "
        f"{r['median_n_observations']:.0f}",
        *(
            [
                f"- with exact GPS (σ 0.05 m, no outliers) the fused signs still miss by "
                f"{r['exact_gps']['fused']['median_m']:.2f} m median, "
                f"**{r['exact_gps']['rms_per_axis_m']:.2f} m rms per axis**: what the track's geometry, "
                "the headings and box sizes leave, shared by every pass; `shared_error_m` "
                f"({s['localize_config']['shared_error_m']}) holds it in accuracy_m, "
                "so fusing more passes keeps the radius honest (below)"
            ]
            if "exact_gps" in r
            else []
        ),
        "",
        "## N passes of the same route (independent GPS noise), fused",
        "",
        "| N | signs | fused median [m] | fused p90 [m] | 1-pass floor median / √N | in accuracy_m | split |",
        "|---|---|---|---|---|---|---|",
    ]
    floor1 = r["passes_same_route"][0]["gps_floor"]["median_m"]
    for p in r["passes_same_route"]:
        q = p["fused"]
        lines.append(
            f"| {p['passes']} | {q['n']} | {q['median_m']:.2f} | {q['p90_m']:.2f} | "
            f"{floor1 / np.sqrt(p['passes']):.2f} | {p['inside_accuracy_share']:.0%} | "
            f"{p['split_share']:.1%} |"
        )
    lines += [
        "",
        "Notes. The floor is the mean GPS error over the frames that saw a sign, as ingest places them "
        "(since session 9 ingest drops single-fix spikes, the simulator's 10–30 m outlier fixes, so the "
        "floor fell); the robust fit drops sightings that disagree, so some signs beat their floor. What "
        "the fused error adds on top of the floor comes from the heading (GPS course, gyro-aided where "
        "the gyroscope earns it: about 1° instead of 3°) and the box-size distances. A *split* sign is "
        "one whose sightings end up in more than one fused sign, i.e. a duplicate on the map. The GPS filter "
        "(paper VI-E) is off by default: it removes every sighting of the signs passed with worse "
        "than average GPS.",
        "",
        "![Fig. 10](fig10_single_view_error.png)",
        "",
        "![passes](passes.png)",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
