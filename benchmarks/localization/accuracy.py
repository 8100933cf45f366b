"""Does ``accuracy_m`` hold 68 % of fused signs on GPS errors that are not the simulator's own?

Tours are simulated (true boxes, no images) on a synthetic route and along the real SimRa rides in
../shared/data/rides/simra (read-only shared data; without it only synthetic routes are used) and their
``gps.csv`` is then re-noised from the true track with error models the simulator does not make:
correlation times of 5–300 s, a slow random-walk drift, phones that under- or over-report their accuracy
(reported = ratio × the true 68 % radius), outlier bursts of several seconds, heavier-tailed (Student-t)
errors, and loggers that write another figure than the 68 % radius (1 σ per axis, a CEP) with and
without tour.toml ``[gps] accuracy_kind`` saying so; and routes whose signs are not all the catalogue's
size (VwV-StVO size classes 1–3, ``SimulationConfig.sign_sizes``). Every condition's tours are projected
and fused with the default LocalizeConfig at ``accuracy_scale = 1``; per true main sign the nearest
fused sign of its class within 15 m gives the error and the raw radius, and every fused sign is
counted as the first of a true sign, one too many (a sign split in two, e.g. by a GPS burst left in
the track, whose fixes put their sightings apart) or of no true sign. The smallest scale at which
the pooled mix holds 68 % (what ``accuracy_m`` promises) is the calibration (a logger left undeclared is
a setting to fix, not a phone to calibrate for: those conditions are shown, not pooled); the table
shows what each condition holds at the shipped scale. A single ride cannot tell its GPS offset from the
sign's position, so a phone that
misreports its accuracy gets radii off by its ratio; each route is therefore also re-noised ``--rides``
times and the rides fused, with and without the repeat-pass check that measures the real accuracy from
the passes of each sign. The rides share their true boxes, so their measurement errors are the same in
every ride: the difference of two passes cannot show them (the hardest case for the check, which scales
only the GPS part).

    python benchmarks/localization/accuracy.py [--seeds 3] [--frames 400] [--rides 3] [--workers 2]
        [--out benchmarks/localization]

Writes accuracy.md, accuracy.json and accuracy_per_sign.csv. About 10 minutes on 2 cores at
``--seeds 6 --frames 600 --rides 3``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import geopandas as gpd
import numpy as np
import pandas as pd

from geosigns.catalogue import load_catalogue
from geosigns.config import LocalizeConfig
from geosigns.errors import GeosignsError
from geosigns.geometry import ACCURACY_KINDS, LocalFrame
from geosigns.ingest import load_tour
from geosigns.localize import fuse, fusion_counts, project_tour
from geosigns.localize.project import geodesic_distance_m
from geosigns.provenance import git_revision
from geosigns.records import CRS
from geosigns.simulate import SIZE_CLASS_MIX, SimulationConfig, simulate_tour
from geosigns.simulate.sensors import burst_error_m

HERE = Path(__file__).resolve().parent
SHARED = HERE.parents[1] / ".." / "shared" / "data"
RIDES = SHARED / "rides" / "simra"
MAPILLARY = SHARED / "mapillary" / "berlin-signs-237-240-241.geojson"
MATCH_M = 15.0


SIZE_CLASSES = SIZE_CLASS_MIX  # VwV-StVO size classes 1-3 at 1:3:1


@dataclass(frozen=True)
class Noise:
    """A GPS error model: Gauss–Markov per axis (``sigma_m`` horizontal RMS, correlation ``tau_s``),
    plus a random-walk drift, Student-t innovations, outlier bursts, and the reported accuracy as
    ``report_ratio`` × the true 68 % radius (jittered ±20 %), written as the ``logger_kind`` figure
    (geometry.ACCURACY_KINDS) and ``declared`` in tour.toml or not; on routes whose signs have the
    catalogue's size or ``sign_sizes`` factors of it."""

    name: str
    sigma_m: float = 3.0
    tau_s: float = 30.0
    drift_mps: float = 0.0  # random-walk step per √s (m/√s)
    t_dof: float | None = None  # Student-t innovations (heavier tails) when set
    burst_rate: float = 0.0  # bursts per fix
    burst_s: float = 5.0
    burst_m: float = 15.0
    report_ratio: float = 1.0
    logger_kind: str = "radius68"
    declared: bool = True
    sign_sizes: tuple[float, ...] = (1.0,)  # the world's, not the GPS's: SimulationConfig.sign_sizes

    @property
    def in_mix(self) -> bool:
        """Pooled for the calibration: every phone, but not a logger left mis-declared."""
        return self.declared or self.logger_kind == "radius68"


URBAN_MIX = Noise("urban mix", sigma_m=4.0, tau_s=90.0, drift_mps=0.1, burst_rate=0.005, report_ratio=0.8)
CONDITIONS = (
    Noise("simulator-like (τ 30 s)"),
    Noise("short correlation (τ 5 s)", tau_s=5.0),
    Noise("long correlation (τ 120 s)", tau_s=120.0),
    Noise("very long correlation (τ 300 s)", tau_s=300.0),
    Noise("drift 0.05 m/√s", drift_mps=0.05),
    Noise("heavy tails (t, 3 dof)", t_dof=3.0),
    Noise("outlier bursts", burst_rate=0.01, burst_s=8.0, burst_m=15.0),
    Noise("phone under-reports ×0.7", report_ratio=0.7),
    Noise("phone under-reports ×0.85", report_ratio=0.85),
    Noise("phone over-reports ×1.4", report_ratio=1.4),
    Noise("poor GPS (5 m, τ 60 s)", sigma_m=5.0, tau_s=60.0),
    Noise("good GPS (1.5 m, τ 60 s)", sigma_m=1.5, tau_s=60.0),
    URBAN_MIX,
    Noise("signs of size classes 1-3 (1:3:1)", sign_sizes=SIZE_CLASSES),
    Noise("every sign size class 1 (420 mm)", sign_sizes=(0.7,)),
    dataclasses.replace(URBAN_MIX, name="urban mix, size classes 1-3", sign_sizes=SIZE_CLASSES),
    Noise("logger writes 1 σ per axis, undeclared", logger_kind="sigma", declared=False),
    Noise("logger writes CEP, undeclared", logger_kind="cep", declared=False),
    Noise("logger writes 1 σ per axis, accuracy_kind = sigma", logger_kind="sigma"),
)


def gps_error(noise: Noise, t_s: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) east/north error in metres and the reported accuracy per fix (the logger's figure)."""
    n = len(t_s)
    sigma_axis = noise.sigma_m / np.sqrt(2.0)
    err = np.zeros((n, 2))
    dt = np.diff(t_s, prepend=t_s[0])
    for axis in range(2):
        shocks = (
            rng.standard_t(noise.t_dof, n) / np.sqrt(noise.t_dof / (noise.t_dof - 2))
            if noise.t_dof
            else rng.normal(size=n)
        )
        x = sigma_axis * shocks[0]
        walk = 0.0
        for i in range(n):
            phi = np.exp(-dt[i] / noise.tau_s) if i else 0.0
            x = phi * x + sigma_axis * np.sqrt(1 - phi**2) * shocks[i] if i else x
            walk += noise.drift_mps * np.sqrt(dt[i]) * rng.normal() if i else 0.0
            err[i, axis] = x + walk
    if noise.burst_rate:
        err += burst_error_m(t_s, noise.burst_rate, noise.burst_s, noise.burst_m, rng)
    radius_68 = 1.51 * sigma_axis  # what an honest phone would report for this model
    accuracy = np.maximum(1.0, noise.report_ratio * radius_68 * np.exp(rng.normal(0.0, 0.2, n)))
    return err, accuracy / ACCURACY_KINDS[noise.logger_kind]


def _epoch_s(times: pd.Series) -> np.ndarray:
    stamps = pd.to_datetime(times, format="ISO8601", utc=True)
    return ((stamps - pd.Timestamp(0, tz="UTC")) / pd.Timedelta(seconds=1)).to_numpy(dtype=float)


def renoise(src: Path, dest: Path, noise: Noise, seed: int) -> None:
    """A copy of the tour whose gps.csv is the true track plus ``noise``."""
    shutil.copytree(src, dest)
    track = pd.read_csv(src / "truth_track.csv")
    gps = pd.read_csv(src / "gps.csv")
    t_track, t_gps = _epoch_s(track["time"]), _epoch_s(gps["time"])
    frame = LocalFrame(float(track["lat"].median()), float(track["lon"].median()))
    east, north = frame.to_local(track["lon"].to_numpy(), track["lat"].to_numpy())
    e, n = np.interp(t_gps, t_track, east), np.interp(t_gps, t_track, north)
    err, accuracy = gps_error(noise, t_gps, np.random.default_rng(seed))
    lon, lat = frame.to_lonlat(e + err[:, 0], n + err[:, 1])
    gps["lat"], gps["lon"], gps["accuracy_m"] = np.round(lat, 8), np.round(lon, 8), np.round(accuracy, 1)
    gps.to_csv(dest / "gps.csv", index=False)
    if noise.declared and noise.logger_kind != "radius68":
        toml = dest / "tour.toml"
        toml.write_text(toml.read_text() + f'\n[gps]\naccuracy_kind = "{noise.logger_kind}"\n')


def score_tour(tour_dirs: list[Path], cfg: LocalizeConfig) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Per true main sign seen in a frame: error of the nearest fused sign of its class, its radius;
    and fusion's counts.

    Several ``tour_dirs`` are re-noised copies of one route (the same signs), fused together as a
    user fuses several rides: their repeat passes measure the GPS accuracy (``checks.repeat_pass_check``)."""
    catalogue = load_catalogue()
    detections = pd.read_csv(tour_dirs[0] / "truth_detections.csv", dtype={"file": str, "class": str})
    obs = pd.concat(
        [project_tour(load_tour(d), detections.drop(columns=["sign_id"]), catalogue, cfg) for d in tour_dirs],
        ignore_index=True,
    )
    observations, signs = fuse(gpd.GeoDataFrame(obs, crs=CRS), catalogue, cfg)
    counts: dict[str, Any] = dict(fusion_counts(observations, signs))
    truth = gpd.read_file(tour_dirs[0] / "ground_truth.geojson")
    rows: list[dict[str, float]] = []
    if truth.empty:
        counts.update(true_signs=0, extra_signs=0, false_signs=len(signs))
        return pd.DataFrame(rows, columns=["error_m", "accuracy_m"]), counts
    seen = set(detections["sign_id"])
    seen_main = truth.loc[(truth["kind"] == "main") & truth["sign_id"].isin(seen)].reset_index(drop=True)
    counts.update(true_signs=len(seen_main), **fused_sign_counts(signs, seen_main))
    for t in seen_main.itertuples():
        same = signs.loc[signs["traffic_sign"].str.split(",").str[0] == t.traffic_sign]
        if same.empty:
            continue
        d = geodesic_distance_m(t.geometry.y, t.geometry.x, same.geometry.y, same.geometry.x)
        k = int(np.argmin(d))
        if d[k] <= MATCH_M:
            rows.append({"error_m": float(d[k]), "accuracy_m": float(same.iloc[k]["accuracy_m"])})
    return pd.DataFrame(rows, columns=["error_m", "accuracy_m"]), counts


def fused_sign_counts(signs: gpd.GeoDataFrame, truth: gpd.GeoDataFrame) -> dict[str, int]:
    """Fused signs one too many for a true sign (the second and later of its class within 15 m of it,
    each fused sign given to its nearest) and fused signs of no true sign."""
    per_true = np.zeros(len(truth), dtype=int)
    false = 0
    for sign in signs.itertuples():
        same = np.flatnonzero(truth["traffic_sign"].to_numpy() == str(sign.traffic_sign).split(",")[0])
        d = geodesic_distance_m(
            sign.geometry.y,
            sign.geometry.x,
            truth.geometry.y.to_numpy()[same],
            truth.geometry.x.to_numpy()[same],
        )
        if len(same) and d.min() <= MATCH_M:
            per_true[same[int(np.argmin(d))]] += 1
        else:
            false += 1
    return {"extra_signs": int(np.maximum(per_true - 1, 0).sum()), "false_signs": false}


def routes(seeds: int, frames: int) -> list[SimulationConfig]:
    base = [SimulationConfig(seed=s, n_frames=frames, render=False) for s in range(seeds)]
    if RIDES.is_dir() and MAPILLARY.is_file():
        for ride in sorted(p for p in RIDES.iterdir() if p.is_file() and not p.suffix):
            base.append(
                SimulationConfig(seed=50, n_frames=frames, render=False, ride=ride, mapillary=MAPILLARY)
            )
    else:
        print(f"note: {RIDES} or {MAPILLARY} missing: synthetic routes only", file=sys.stderr)
    return base


def choose_scale(pooled: pd.DataFrame, held: float = 0.68) -> float:
    """The smallest scale at which the pooled mix holds ``held``, what ``accuracy_m`` promises.

    Sessions 10–18 took the largest scale holding at most 75 % (the top of the 60–75 % goal), which
    leaned on radii made too wide by the configured ray noise; with the noise each tour measures
    (``checks.ray_noise_check``) that rule put the mix at the band's edge, 3 conditions of 17 inside."""
    scales = np.round(np.arange(0.70, 1.801, 0.01), 2)
    fits = [float(x) for x in scales if coverage(pooled, float(x)) >= held]
    return min(fits) if fits else float(scales[-1])


def coverage(per_sign: pd.DataFrame, scale: float) -> float:
    return (
        float((per_sign["error_m"] <= scale * per_sign["accuracy_m"]).mean())
        if len(per_sign)
        else float("nan")
    )


def score_condition(
    c: int, worlds: dict[tuple[float, ...], list[Path]], tmp: Path, raw_cfg: LocalizeConfig, n_rides: int
) -> tuple[pd.DataFrame, pd.DataFrame, list[float], dict[str, int]]:
    """One condition on every route: scored signs of one ride; of ``n_rides`` rides fused, with the
    reported accuracy and with the repeat-pass check (column ``check``); the check's factor per route;
    the one ride's fused-sign counts (:func:`fused_sign_counts`)."""
    noise = CONDITIONS[c]
    unchecked = dataclasses.replace(raw_cfg, min_repeat_pairs=0)
    single, multi, factors = [], [], []
    fused = {"true_signs": 0, "extra_signs": 0, "false_signs": 0}
    for k, base in enumerate(worlds[noise.sign_sizes]):
        rides = [tmp / f"c{c}-r{k}-{j}" for j in range(max(n_rides, 1))]
        for j, ride in enumerate(rides):
            renoise(base, ride, noise, seed=1000 * c + k + 500 * j)
        per_sign, counts = score_tour(rides[:1], raw_cfg)
        single.append(per_sign)
        fused = {key: n + int(counts[key]) for key, n in fused.items()}
        if n_rides >= 2:
            measured, counts = score_tour(rides, raw_cfg)
            multi += [
                score_tour(rides, unchecked)[0].assign(check="reported"),
                measured.assign(check="measured"),
            ]
            if counts["independent_pairs"]:
                factors.append(float(counts["accuracy_factor"]))
    print(f"{noise.name}: {sum(len(p) for p in single)} signs", file=sys.stderr)
    empty = pd.DataFrame(columns=["error_m", "accuracy_m", "check"])
    return (
        pd.concat(single, ignore_index=True),
        pd.concat(multi, ignore_index=True) if multi else empty,
        factors,
        fused,
    )


def simulate_routes(folder: Path, seeds: int, frames: int, sign_sizes: tuple[float, ...]) -> list[Path]:
    """The :func:`routes` simulated into ``folder`` (true boxes, no images), their signs ``sign_sizes``."""
    tours = []
    for k, sim in enumerate(routes(seeds, frames)):
        out, sim = folder / f"route{k}", dataclasses.replace(sim, sign_sizes=sign_sizes)
        try:
            simulate_tour(out, sim)
        except GeosignsError as exc:  # a short real ride: as many frames as it lasts
            print(f"note: {exc}; using 290 frames", file=sys.stderr)
            simulate_tour(out, dataclasses.replace(sim, n_frames=290), force=True)
        tours.append(out)
    return tours


def simulate_and_score(
    seeds: int, frames: int, raw_cfg: LocalizeConfig, n_rides: int, workers: int
) -> tuple[
    dict[str, pd.DataFrame], dict[str, pd.DataFrame], dict[str, list[float]], dict[str, dict[str, int]], int
]:
    """Per condition, the scored signs of every route re-noised that way (one ride), of ``n_rides`` of
    it fused, the repeat-pass factors and the one ride's fused-sign counts; and the number of routes."""
    with tempfile.TemporaryDirectory() as tmp:
        worlds = {
            sizes: simulate_routes(Path(tmp) / f"world{w}", seeds, frames, sizes)
            for w, sizes in enumerate(dict.fromkeys(c.sign_sizes for c in CONDITIONS))
        }
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [
                pool.submit(score_condition, c, worlds, Path(tmp), raw_cfg, n_rides)
                for c in range(len(CONDITIONS))
            ]
            results = [f.result() for f in futures]
    names = [n.name for n in CONDITIONS]
    return (
        {n: r[0] for n, r in zip(names, results, strict=True)},
        {n: r[1] for n, r in zip(names, results, strict=True)},
        {n: r[2] for n, r in zip(names, results, strict=True)},
        {n: r[3] for n, r in zip(names, results, strict=True)},
        len(worlds[(1.0,)]),
    )


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=3, help="synthetic routes (plus each real ride)")
    parser.add_argument("--frames", type=int, default=400)
    parser.add_argument("--rides", type=int, default=3, help="re-noised rides of each route fused (0: none)")
    parser.add_argument("--workers", type=int, default=2, help="processes (conditions run in parallel)")
    parser.add_argument("--out", type=Path, default=HERE)
    parser.add_argument(
        "--per-sign", type=Path, help="re-score a saved accuracy_per_sign.csv (no simulation)"
    )
    args = parser.parse_args()
    shipped = LocalizeConfig()
    raw_cfg = dataclasses.replace(shipped, accuracy_scale=1.0)
    factors: dict[str, list[float]] = {}
    fused: dict[str, dict[str, int]] = {}
    if args.per_sign is not None:
        saved = pd.read_csv(args.per_sign)
        names = list(dict.fromkeys(saved["condition"]))
        check = saved["check"].fillna("") if "check" in saved else pd.Series("", index=saved.index)
        per_condition = {n: saved.loc[(saved["condition"] == n) & (check == "")] for n in names}
        several = {n: saved.loc[(saved["condition"] == n) & (check != "")] for n in names}
        n_routes: int | str = "saved"
    else:
        per_condition, several, factors, fused, n_routes = simulate_and_score(
            args.seeds, args.frames, raw_cfg, args.rides, args.workers
        )
    unpooled = {c.name for c in CONDITIONS if not c.in_mix}
    mix = {n: p for n, p in per_condition.items() if n not in unpooled}
    pooled = pd.concat(mix.values(), ignore_index=True)
    calibrated = choose_scale(pooled)
    rows = []
    for name, per_sign in per_condition.items():
        rows.append(
            {
                "condition": name,
                "in_mix": name in mix,
                "signs": len(per_sign),
                "median_error_m": round(float(per_sign["error_m"].median()), 2),
                "median_accuracy_m_raw": round(float(per_sign["accuracy_m"].median()), 2),
                "held_at_scale_1": round(coverage(per_sign, 1.0), 3),
                "held_at_shipped_scale": round(coverage(per_sign, shipped.accuracy_scale), 3),
                "held_at_calibrated_scale": round(coverage(per_sign, calibrated), 3),
                **fused.get(name, {}),
                **several_rides_row(several.get(name), factors.get(name, []), shipped.accuracy_scale),
            }
        )
    result = {
        "command": "python benchmarks/localization/accuracy.py " + " ".join(sys.argv[1:]),
        "git_revision": git_revision(),
        "routes": n_routes,
        "frames_per_route": args.frames,
        "rides_fused": args.rides,
        "shipped_accuracy_scale": shipped.accuracy_scale,
        "calibrated_accuracy_scale": round(calibrated, 3),
        "pooled_held_at_shipped_scale": round(coverage(pooled, shipped.accuracy_scale), 3),
        "pooled_held_at_calibrated_scale": round(coverage(pooled, calibrated), 3),
        "conditions_inside_60_75_at_shipped_scale": sum(
            0.60 <= coverage(p, shipped.accuracy_scale) <= 0.75 for p in mix.values()
        ),
        "conditions_inside_60_75_at_calibrated_scale": sum(
            0.60 <= coverage(p, calibrated) <= 0.75 for p in mix.values()
        ),
        "conditions_in_mix": len(mix),
        **{
            f"conditions_inside_60_75_rides_{kind}": sum(
                0.60 <= r[f"rides_held_{kind}"] <= 0.75
                for r in rows
                if f"rides_held_{kind}" in r and r["in_mix"]
            )
            for kind in ("reported", "measured")
        },
        "conditions": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    per_sign_all = pd.concat(
        [p.assign(condition=n) for n, p in per_condition.items()]
        + [p.assign(condition=n) for n, p in several.items()],
        ignore_index=True,
    )
    per_sign_all.round(3).to_csv(args.out / "accuracy_per_sign.csv", index=False)
    (args.out / "accuracy.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / "accuracy.md").write_text(markdown(result))
    print(markdown(result))
    return 0


def several_rides_row(per_sign: pd.DataFrame | None, factors: list[float], scale: float) -> dict[str, Any]:
    """Coverage of several fused rides with the reported accuracy and with what repeat passes measured."""
    if per_sign is None or per_sign.empty:
        return {}
    row: dict[str, Any] = {
        f"rides_held_{kind}": round(coverage(per_sign.loc[per_sign["check"] == kind], scale), 3)
        for kind in ("reported", "measured")
    }
    row["rides_signs"] = int((per_sign["check"] == "measured").sum())
    row["factors"] = [round(f, 2) for f in factors]
    return row


def fused_cell(c: dict[str, Any]) -> str:
    if "true_signs" not in c:
        return "—"
    true = max(int(c["true_signs"]), 1)
    return (
        f"{c['extra_signs']} / {c['false_signs']} "
        f"({c['extra_signs'] / true:.1%} / {c['false_signs'] / true:.1%} of {c['true_signs']})"
    )


def markdown(r: dict[str, Any]) -> str:
    lines = [
        "# accuracy_m on GPS errors that are not the simulator's",
        "",
        f"`{r['command']}` at git {r['git_revision']}: {r['routes']} routes × {r['frames_per_route']} frames"
        " (synthetic + the real SimRa rides with Mapillary sign positions), true boxes, each route re-noised"
        " per condition; default LocalizeConfig.",
        "",
        f"Calibrated `accuracy_scale` (the smallest at which the pooled mix holds 68 %): "
        f"**{r['calibrated_accuracy_scale']}** — {r['conditions_inside_60_75_at_calibrated_scale']} of "
        f"{r['conditions_in_mix']} conditions of the mix inside, "
        f"pooled {r['pooled_held_at_calibrated_scale']:.0%}. "
        f"Shipped scale {r['shipped_accuracy_scale']}: "
        f"{r['conditions_inside_60_75_at_shipped_scale']} inside, "
        f"pooled {r['pooled_held_at_shipped_scale']:.0%}. Per-sign data: accuracy_per_sign.csv.",
        "",
        f"{r['rides_fused']} rides of each route fused (each re-noised by the condition; a user fusing"
        " several rides of a commute): with the reported accuracy, and with what the repeat passes measured"
        f" (`checks.repeat_pass_check`): {r.get('conditions_inside_60_75_rides_reported', 0)} and "
        f"**{r.get('conditions_inside_60_75_rides_measured', 0)}** of {r['conditions_in_mix']} conditions"
        " inside."
        " Factors: what the check applied per route (1: too few independent pairs, not applied).",
        "",
        "Conditions marked *not pooled* are loggers whose figure is not a 68 % radius and whose tour.toml"
        " does not say so (`[gps] accuracy_kind`): shown for what such a setting costs, left out of the"
        " calibration and the counts.",
        "",
        "| condition | signs | median error [m] | median raw radius [m] | held, scale 1 | held, shipped "
        "| held, calibrated | fused signs: one too many / of no true sign | rides fused: held, reported "
        "| held, measured | factors |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in r["conditions"]:
        pooled = "" if c.get("in_mix", True) else " (*not pooled*)"
        lines.append(
            f"| {c['condition']}{pooled} | {c['signs']} | {c['median_error_m']} | "
            f"{c['median_accuracy_m_raw']} | "
            f"{c['held_at_scale_1']:.0%} | {c['held_at_shipped_scale']:.0%} | "
            f"{c['held_at_calibrated_scale']:.0%} | {fused_cell(c)} | "
            f"{c.get('rides_held_reported', float('nan')):.0%} | "
            f"{c.get('rides_held_measured', float('nan')):.0%} | "
            f"{' '.join(f'{f:g}' for f in c.get('factors', []))} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
