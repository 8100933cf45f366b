"""Speed of detection per full-HD frame, as a ratio to the reference CNN pyramid timed in the same run.

Machines differ from session to session (one had AMX, another plain AVX-512), so every time here is also
given as a ratio to ``../shared/tools/ref_pyramid.py`` (a plain fp32 5-convolution pyramid, 8 scales, over
one 1080×1920 image), which is run at the start and at the end of this script.

What it measures, on frames of a simulated 1920×1080 tour (written under --work), the posts in front of
the simulator's drawn façades (``--backdrop drawn``, the default) or of real street photos
(``--backdrop photos``: GTSDB test frames 500–599 without a catalogue sign, from ../shared/data/gtsdb,
upscaled; the window gate passes more windows on a real street's clutter; outputs results-photos.*):

* per step (resize + normalise, window gate, CNN^F, colour cells, forest, head, boxes) for the shipped
  model (with its window gate, and exact: every window) and for the paper's path (forest only, relu3
  only, first scale 1: ``benchmarks/gtsdb10/model-paper``), median over --frames frames, model load
  excluded, in this process with torch on all cores;
* the patch-wise baseline (cut each 32×32 window, run CNN^F on it, scikit-learn's forest on its vector),
  timed on 50 windows and extrapolated to the shipped pyramid's window count;
* `geosigns detect` on one frame as a new user runs it: wall time, CPU time / wall time (cores busy) and
  peak memory (includes imports and the model load);
* `geosigns process` on the whole tour (--tour-frames, default 200): frames per second of each stage.

Reads ``../shared/tools/ref_pyramid.py`` and ``benchmarks/gtsdb10/model-paper`` (the paper path); skips
with a message when the reference is missing. Writes results.json and results.md beside this script.

    python benchmarks/speed/run.py            # about 25 min on a 2-core machine
    python benchmarks/speed/run.py --backdrop photos --frames 8 --no-process
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geosigns.config import DetectConfig
from geosigns.detect import load_model
from geosigns.detect.detector import detect_image, model_scales
from geosigns.detect.features import output_size
from geosigns.images import read_image
from geosigns.provenance import git_revision

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
REF = REPO / ".." / "shared" / "tools" / "ref_pyramid.py"
GTSDB = REPO / ".." / "shared" / "data" / "gtsdb"
PAPER_MODEL = REPO / "benchmarks" / "gtsdb10" / "model-paper"
STEPS = ("resize", "gate", "cnn", "colour", "forest", "head", "boxes")
COLUMNS = ("shipped", "shipped_exact", "paper")


def reference_s() -> float:
    out = subprocess.run([sys.executable, str(REF)], check=True, capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def cpu_flags() -> list[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    flags = next(
        (line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), []
    )
    return sorted(f for f in flags if f.startswith(("avx512", "amx", "avx_vnni")) or f in ("avx2", "fma"))


def step_times(model_path: Path | None, frames: list[Path], gate: bool = True) -> dict[str, Any]:
    """Median seconds per step and in all, over the frames (one warm-up frame first)."""
    model = load_model(model_path)
    cfg = DetectConfig(gate=gate)
    images = [read_image(f) for f in frames]
    detect_image(model, images[0], cfg)  # warm-up: numba's cached kernel, oneDNN's primitives
    per_frame = []
    for image in images:
        timings: dict[str, float] = {}
        started = time.perf_counter()
        boxes = detect_image(model, image, cfg, timings=timings)
        timings["total"] = time.perf_counter() - started
        timings["boxes_found"] = len(boxes)
        per_frame.append(timings)
    keys = [k for k in (*STEPS, "total") if any(k in t for t in per_frame)]
    height, width = images[0].shape[:2]
    scales = model_scales(model, cfg, width)
    windows = sum(output_size(round(height * s)) * output_size(round(width * s)) for s in scales)
    return {
        "model": "shipped" if model_path is None else str(model_path.relative_to(REPO)),
        "gate": gate and model.gate is not None,
        "scales": [round(s, 4) for s in scales],
        "combine": model.combine,
        "colour_cells": model.colour_cells,
        "windows": windows,
        "median_s": {k: round(statistics.median(t.get(k, 0.0) for t in per_frame), 3) for k in keys},
        "boxes_per_frame": [int(t["boxes_found"]) for t in per_frame],
    }


def patchwise_s(frame: Path, windows: int) -> dict[str, Any]:
    """Per-window cost of the patch-wise classifier, extrapolated to ``windows`` windows."""
    from sklearn.ensemble import RandomForestClassifier

    from geosigns.detect.crops import crop_window
    from geosigns.detect.fcn import FcnFeatures
    from geosigns.detect.features import preprocess

    model = load_model(None)
    image = read_image(frame)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, model.feature_dim)).astype(np.float32)
    forest = RandomForestClassifier(n_estimators=100, random_state=0).fit(x, np.arange(500) % 11)
    body = FcnFeatures(model.feature_net, model.colour_cells)
    n = 50
    started = time.perf_counter()
    with torch.no_grad():
        for i in range(n):
            patch = crop_window(image, (8 * i, 100, 8 * i + 32, 132))
            forest.predict_proba(body(preprocess(patch[None])).flatten(1).numpy())
    per_window = (time.perf_counter() - started) / n
    return {"per_window_s": per_window, "windows": windows, "extrapolated_s": round(per_window * windows, 1)}


_MEASURE = (
    "import json, resource, subprocess, sys, time; t = time.perf_counter(); "
    "subprocess.run(sys.argv[1:], check=True, capture_output=True); w = time.perf_counter() - t; "
    "r = resource.getrusage(resource.RUSAGE_CHILDREN); "
    "print(json.dumps([w, r.ru_utime + r.ru_stime, r.ru_maxrss]))"
)
"""Runs a command as the only child of a fresh process, so that its peak memory is its own (a process's
RUSAGE_CHILDREN keeps the largest child it ever waited for, e.g. the reference pyramid)."""


def cli_detect(frame: Path) -> dict[str, Any]:
    """`geosigns detect FRAME` in a fresh process: wall, CPU/wall and peak resident memory."""
    out = subprocess.run(
        [sys.executable, "-c", _MEASURE, "geosigns", "-q", "detect", str(frame)],
        check=True,
        capture_output=True,
        text=True,
    )
    wall, cpu, peak_kb = json.loads(out.stdout)
    return {
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "cores_busy": round(cpu / wall, 2),
        "peak_rss_mb": round(peak_kb / 1024),
    }


def process_tour(tour: Path, out: Path) -> dict[str, Any]:
    """`geosigns process` on the whole tour: per-stage frames/s and CPU/wall."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    subprocess.run(
        ["geosigns", "-q", "process", str(tour), "-o", str(out), "--force", "--format", "json"],
        check=True,
        capture_output=True,
    )
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    stages = {}
    for stage in ("ingest", "filter", "detect", "localize", "export"):
        report = json.loads((out / "reports" / f"{stage}.json").read_text())
        stages[stage] = {k: report.get(k) for k in ("frames", "kept", "wall_s", "frames_per_s")}
    return {"wall_s": round(wall, 1), "cores_busy": round(cpu / wall, 2), "stages": stages}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=3, help="frames timed per model")
    parser.add_argument("--tour-frames", type=int, default=200)
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "geosigns-speed")
    parser.add_argument("--no-process", action="store_true", help="skip the `geosigns process` run")
    parser.add_argument(
        "--backdrop",
        choices=("drawn", "photos"),
        default="drawn",
        help="behind the posts: the simulator's drawn scenery, or GTSDB street photos 500-599",
    )
    args = parser.parse_args()
    if not REF.exists():
        print(f"skip: reference workload {REF} not found (../shared beside the repository)")
        return 0
    if args.backdrop == "photos" and not (GTSDB / "gt.txt").is_file():
        print(f"skip: street photos {GTSDB} not found (../shared beside the repository)")
        return 0
    from geosigns.simulate import SimulationConfig, simulate_tour

    backdrops: tuple[Path, ...] = ()
    if args.backdrop == "photos":
        from geosigns.train.default_model import SharedData, street_photos

        backdrops = street_photos(SharedData(REPO / ".." / "shared"))
    tour = args.work / ("tour-1080p" if args.backdrop == "drawn" else "tour-1080p-photos")
    if not (tour / "frames.csv").exists():
        cfg = SimulationConfig(
            seed=0, n_frames=args.tour_frames, image_width_px=1920, image_height_px=1080, backdrops=backdrops
        )
        simulate_tour(tour, cfg, force=True)
    frames = sorted((tour / "images").glob("*.jpg"))[:: max(1, args.tour_frames // args.frames)][
        : args.frames
    ]

    results: dict[str, Any] = {
        "command": " ".join(["python", "benchmarks/speed/run.py", *sys.argv[1:]]),
        "git_revision": git_revision(),
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": torch.get_num_threads(),
            "flags": cpu_flags(),
            "torch": torch.__version__,
        },
        "frame_px": list(read_image(frames[0]).shape[:2]),
        "backdrop": args.backdrop,
    }
    ref_start = reference_s()
    results["shipped"] = step_times(None, frames)
    results["shipped_exact"] = step_times(None, frames, gate=False)
    results["paper"] = step_times(PAPER_MODEL, frames) if PAPER_MODEL.exists() else None
    results["patchwise"] = patchwise_s(frames[0], results["shipped"]["windows"])
    results["cli_detect"] = cli_detect(frames[0])
    if not args.no_process:
        results["process"] = process_tour(tour, args.work / "out")
    ref_end = reference_s()
    ref = (ref_start + ref_end) / 2
    results["reference_s"] = {"start": ref_start, "end": ref_end, "mean": round(ref, 3)}
    for name in COLUMNS:
        if results[name] is not None:
            results[name]["ratio_to_reference"] = round(results[name]["median_s"]["total"] / ref, 2)
    results["patchwise"]["ratio_to_reference"] = round(results["patchwise"]["extrapolated_s"] / ref, 1)
    stem = "results" if args.backdrop == "drawn" else "results-photos"
    (HERE / f"{stem}.json").write_text(json.dumps(results, indent=2) + "\n")
    (HERE / f"{stem}.md").write_text(markdown(results))
    print(markdown(results))
    return 0


def markdown(r: dict[str, Any]) -> str:
    ref = r["reference_s"]["mean"]
    lines = [
        "# Detection speed per full-HD frame (benchmarks/speed/run.py)",
        "",
        f"`{r['command']}` at {r['git_revision']}; {r['machine']['cores']} threads, CPU flags "
        f"{', '.join(r['machine']['flags']) or 'n/a'}; torch {r['machine']['torch']}; frames "
        f"{r['frame_px'][1]}×{r['frame_px'][0]} of a simulated tour"
        + (", the posts in front of GTSDB street photos." if r.get("backdrop") == "photos" else "."),
        "",
        f"Reference pyramid (`../shared/tools/ref_pyramid.py`, same run): **{ref:.2f} s** "
        f"(start {r['reference_s']['start']:.2f}, end {r['reference_s']['end']:.2f}).",
        "",
        "| step (median s per frame) | " + " | ".join(n for n in COLUMNS if r.get(n)) + " |",
        "|---|" + "---|" * sum(1 for n in COLUMNS if r.get(n)),
    ]
    models = [r[n] for n in COLUMNS if r.get(n)]
    for step in (*STEPS, "total"):
        cells = [f"{m['median_s'].get(step, 0.0):.2f}" for m in models]
        lines.append(f"| {step} | " + " | ".join(cells) + " |")
    lines.append(
        "| **ratio to reference** | " + " | ".join(f"**{m['ratio_to_reference']}×**" for m in models) + " |"
    )
    lines.append("| windows per frame | " + " | ".join(f"{m['windows']:,}" for m in models) + " |")
    lines.append("| pyramid | " + " | ".join(f"{m['scales'][0]} … {m['scales'][-1]}" for m in models) + " |")
    p = r["patchwise"]
    lines += [
        "",
        "Patch-wise baseline (crop + CNN^F + scikit-learn forest per window): "
        f"{p['per_window_s'] * 1e3:.2f} ms "
        f"per window × {p['windows']:,} windows ≈ **{p['extrapolated_s']:,} s** per frame "
        f"({p['ratio_to_reference']}× the reference).",
        "",
        f"`geosigns detect` on one frame in a new process (imports and model load included): "
        f"{r['cli_detect']['wall_s']} s wall, {r['cli_detect']['cores_busy']} cores busy on average, peak "
        f"memory {r['cli_detect']['peak_rss_mb']} MB.",
    ]
    if "process" in r:
        pr = r["process"]
        lines += [
            "",
            f"`geosigns process` on the {pr['stages']['ingest']['frames']}-frame tour: {pr['wall_s']} s, "
            f"{pr['cores_busy']} cores busy on average.",
            "",
            "| stage | frames | wall s | frames/s |",
            "|---|---|---|---|",
        ]
        for stage, s in pr["stages"].items():
            lines.append(f"| {stage} | {s['frames']} | {s['wall_s']} | {s['frames_per_s']} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
