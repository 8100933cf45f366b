"""How faithful the simulator is: its sign drawings against the official ones, its GPS error, its speed.

1. Drawings: each of the project's own drawings (``geosigns/simulate/drawings.py``) and each official
   drawing (``../shared/data/signs/DE-png``, rendered from Wikimedia Commons) is reduced to a 32×32 RGB
   patch on grey — the detector's window size — and compared by normalised cross-correlation. A drawing
   is faithful when it correlates best with its own official sign, clearly above every other class.
2. GPS: the error model of ``simulate_gps`` over a 2-hour synthetic ride (seed 0, defaults: 3 m RMS,
   τ = 30 s, 1.5 % outliers): RMS, lag-1 autocorrelation, outlier share, and how often the true error is
   inside the reported ``accuracy_m`` (a phone's accuracy is meant as a 68 % radius).
3. Speed: wall time of ``simulate_tour`` for 60 frames at 1280×720, rendered and with ``render=False``.

Writes ``results.json`` and ``results.md`` next to this script. Part 1 is skipped, with a message, when
the shared data is absent.

    python benchmarks/simulate/run.py
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from geosigns.catalogue import load_catalogue
from geosigns.geometry import LocalFrame
from geosigns.provenance import git_revision
from geosigns.simulate import SimulationConfig, simulate_tour
from geosigns.simulate.drawings import draw_sign
from geosigns.simulate.sensors import simulate_gps
from geosigns.simulate.trajectory import synthetic_trajectory

HERE = Path(__file__).resolve().parent
REPO = Path(__file__).resolve().parents[2]
OFFICIAL_PNG = REPO / ".." / "shared" / "data" / "signs" / "DE-png"
PATCH_PX = 32


def _patch(bgra: np.ndarray) -> np.ndarray:
    """Zero-mean, unit-variance 32×32 patch of a face composited on grey and padded to a square."""
    alpha = bgra[..., 3:4].astype(float) / 255.0
    rgb = bgra[..., :3] * alpha + 128.0 * (1.0 - alpha)
    h, w = rgb.shape[:2]
    side = max(h, w)
    square = np.full((side, side, 3), 128.0)
    square[(side - h) // 2 : (side - h) // 2 + h, (side - w) // 2 : (side - w) // 2 + w] = rgb
    small = cv2.resize(square.astype(np.uint8), (PATCH_PX, PATCH_PX), interpolation=cv2.INTER_AREA)
    v = small.astype(float).ravel()
    return (v - v.mean()) / v.std()


def drawings_vs_official() -> dict[str, Any] | None:
    if not OFFICIAL_PNG.is_dir():
        print(f"skipping the drawing comparison: {OFFICIAL_PNG} is absent", file=sys.stderr)
        return None
    catalogue = load_catalogue()
    official = {}
    for sign in catalogue.signs:
        png = OFFICIAL_PNG / str(sign.template).replace(".svg", ".png")
        image = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        if image is None or image.shape[2] != 4:
            print(f"skipping the drawing comparison: cannot read {png} as RGBA", file=sys.stderr)
            return None
        official[sign.code] = _patch(image)
    rows = []
    for sign in catalogue.signs:
        mine = _patch(draw_sign(sign))
        ncc = {code: float(mine @ ref / mine.size) for code, ref in official.items()}
        nearest_other = max((c for c in ncc if c != sign.code), key=ncc.__getitem__)
        rows.append(
            {
                "code": sign.code,
                "ncc_own": round(ncc[sign.code], 3),
                "nearest_other": nearest_other,
                "ncc_nearest_other": round(ncc[nearest_other], 3),
                "own_is_best": ncc[sign.code] > ncc[nearest_other],
            }
        )
    return {"patch_px": PATCH_PX, "signs": rows, "own_best": sum(r["own_is_best"] for r in rows)}


def gps_model() -> dict[str, Any]:
    cfg = SimulationConfig()
    traj = synthetic_trajectory(np.random.default_rng(0), 7200.0, LocalFrame(cfg.origin_lat, cfg.origin_lon))
    t = np.arange(1.0, 7199.0, cfg.gps_interval_s)
    table, err, outliers = simulate_gps(traj, t, cfg, np.random.default_rng(0))
    radial = np.hypot(err[:, 0], err[:, 1])
    good = ~outliers
    pairs = good[:-1] & good[1:]
    lag1 = np.corrcoef(err[:-1, 0][pairs], err[1:, 0][pairs])[0, 1]
    accuracy = table["accuracy_m"].to_numpy()
    return {
        "fixes": len(t),
        "sigma_m": cfg.gps_sigma_m,
        "tau_s": cfg.gps_tau_s,
        "rms_error_m_without_outliers": round(float(np.sqrt(np.mean(radial[good] ** 2))), 2),
        "rms_error_m_all": round(float(np.sqrt(np.mean(radial**2))), 2),
        "median_error_m": round(float(np.median(radial)), 2),
        "lag1_autocorrelation": round(float(lag1), 3),
        "lag1_expected": round(float(np.exp(-cfg.gps_interval_s / cfg.gps_tau_s)), 3),
        "outlier_share": round(float(outliers.mean()), 4),
        "mean_reported_accuracy_m": round(float(accuracy.mean()), 2),
        "inside_reported_accuracy": round(float((radial[good] <= accuracy[good]).mean()), 3),
        "corr_accuracy_vs_error": round(float(np.corrcoef(accuracy[good], radial[good])[0, 1]), 3),
    }


def speed() -> dict[str, Any]:
    out: dict[str, Any] = {"frames": 60, "image": "1280x720"}
    with tempfile.TemporaryDirectory() as tmp:
        for render in (True, False):
            cfg = SimulationConfig(
                seed=9, n_frames=60, image_width_px=1280, image_height_px=720, render=render
            )
            start = time.perf_counter()
            simulate_tour(Path(tmp) / f"render-{render}", cfg)
            out["rendered_s" if render else "no_images_s"] = round(time.perf_counter() - start, 2)
    return out


def _markdown(results: dict[str, Any]) -> str:
    lines = [
        "# Simulator fidelity",
        "",
        f"Made by `python benchmarks/simulate/run.py` at git {results['git_revision']}.",
        "",
    ]
    drawings = results["drawings"]
    if drawings is None:
        lines += ["Drawings: not measured (official drawings absent).", ""]
    else:
        lines += [
            f"## Own drawings vs official drawings ({drawings['patch_px']}×{drawings['patch_px']} px, "
            "normalised cross-correlation)",
            "",
            f"{drawings['own_best']} of {len(drawings['signs'])} drawings correlate best with their own sign",
            "",
            "| sign | own | nearest other sign | its NCC |",
            "|---|---|---|---|",
        ]
        lines += [
            f"| {r['code']} | {r['ncc_own']:.3f} | {r['nearest_other']} | {r['ncc_nearest_other']:.3f} |"
            for r in drawings["signs"]
        ]
        lines.append("")
    g, sp = results["gps"], results["speed"]
    lines += [
        f"## GPS error model ({g['fixes']} fixes, σ = {g['sigma_m']} m RMS, τ = {g['tau_s']} s)",
        "",
        f"- RMS error {g['rms_error_m_without_outliers']} m without outliers, {g['rms_error_m_all']} m with; "
        f"median {g['median_error_m']} m",
        f"- lag-1 autocorrelation {g['lag1_autocorrelation']} (Gauss–Markov: {g['lag1_expected']})",
        f"- outliers {100 * g['outlier_share']:.2f} % of fixes",
        f"- mean reported accuracy {g['mean_reported_accuracy_m']} m; true error inside it for "
        f"{100 * g['inside_reported_accuracy']:.1f} % of fixes; correlation {g['corr_accuracy_vs_error']}",
        "",
        "## Speed",
        "",
        f"- {sp['frames']} frames {sp['image']}: "
        f"{sp['rendered_s']} s rendered, {sp['no_images_s']} s with `render=False`",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    results = {
        "git_revision": git_revision(),
        "drawings": drawings_vs_official(),
        "gps": gps_model(),
        "speed": speed(),
    }
    (HERE / "results.json").write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    (HERE / "results.md").write_text(_markdown(results), encoding="utf-8")
    print(_markdown(results))


if __name__ == "__main__":
    main()
