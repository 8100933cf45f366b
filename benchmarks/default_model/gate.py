"""What a model's window gate changes against the exact path (every window), on data it never saw.

The gate itself is trained by the library recipe (``geosigns.train.recipe``, ``--gate`` of
``geosigns train forest``; ``build.py`` trains the shipped one). Here the model (default: the shipped
one) is run exactly and gated on

* the default-model test: the rendered scenes on GTSDB 500-599 of build.py (same seed), plus more;
* the real GTSDB frames showing a DE:267 (GTSRB 17) sign;
* the sample tour (simulated, 1280×720).

For each: mAP over every candidate down to t_min, precision / recall at the model's t_c, the fraction of
windows the gate passes, and seconds per frame. Exact and gated boxes come from one CNN pass per frame
(:func:`geosigns.evaluate.labelled.detect_variants`: the gated maps are the exact ones with rejected
windows set to background, which the tiled path computes to float rounding; tests/detect/test_gate.py);
the seconds are those of ``geosigns detect`` with and without ``--exact``.

Reads ../shared (GTSDB frames, sign drawings) and writes gate.json / gate.md beside this script.

    python benchmarks/default_model/gate.py [--model M] [--extra-test-scenes 30]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geosigns.config import DetectConfig
from geosigns.detect.detector import model_scales
from geosigns.detect.fcn import resize_image
from geosigns.detect.features import preprocess
from geosigns.detect.gate import pass_mask
from geosigns.detect.model import DetectorModel, load_model
from geosigns.evaluate.detection import score_detections
from geosigns.evaluate.labelled import LabelledImage, detect_labelled, detect_variants
from geosigns.provenance import finite, git_revision
from geosigns.train import default_model as dm
from geosigns.train import synth

log = logging.getLogger("gate")
HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SHARED = dm.SharedData(REPO / ".." / "shared")


def compare(model: DetectorModel, images: Sequence[LabelledImage], cfg: DetectConfig) -> dict[str, Any]:
    """Exact vs gated: mAP, P/R at t_c, windows passed, seconds per image of each path."""
    assert model.gate is not None
    codes = sorted({str(c) for im in images for c in im.truth.labels})
    truths = [im.truth for im in images]
    found = {
        "exact": detect_variants(model, images, replace(cfg, gate=False), [model.combine])[model.combine],
        "gated": detect_variants(model, images, cfg, [model.combine])[model.combine],
    }
    passed = []
    with torch.no_grad():
        for image in images:
            rgb = image.rgb()
            masks = [
                pass_mask(model.net.gate(preprocess(resize_image(rgb, s)[None]))[0, 0], model.gate.threshold)
                for s in model_scales(model, cfg)
            ]
            passed.append(float(np.mean([m.mean() for m in masks])))
    seconds = {}
    for name, path_cfg in (("exact", replace(cfg, gate=False)), ("gated", cfg)):
        started = time.perf_counter()
        detect_labelled(model, images, path_cfg)
        seconds[name] = round((time.perf_counter() - started) / len(images), 2)
    result: dict[str, Any] = {
        name: {
            k: v
            for k, v in score_detections(boxes, truths, codes, model.thresholds).items()
            if k != "per_class"
        }
        for name, boxes in found.items()
    }
    result.update(
        windows_passed=round(float(np.mean(passed)), 4),
        seconds_per_image=seconds,
        image_px=list(images[0].rgb().shape[:2]),
        map_difference=round(result["gated"]["map"] - result["exact"]["map"], 4),
    )
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=None, help="a model with a gate (default: shipped)")
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "geosigns-gate")
    parser.add_argument("--test-scenes", type=int, default=30)
    parser.add_argument("--extra-test-scenes", type=int, default=90)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    if (skip := SHARED.skip_line()) is not None:
        print(skip)
        return 0
    torch.set_num_threads(2)
    started = time.time()
    command = " ".join(
        ["python", "benchmarks/default_model/gate.py", *(argv if argv is not None else sys.argv[1:])]
    )
    model = load_model(args.model)
    if model.gate is None:
        print(f"skip: {args.model or 'the shipped model'} has no window gate")
        return 0
    numbers = SHARED.split(dm.TEST_FRAMES)
    sets = {
        "default_model_test": (
            dm.eval_scenes(
                synth.gtsdb_backgrounds(SHARED.gtsdb, numbers[: args.test_scenes]),
                model.catalogue,
                dm.TEST_SEED,
                args.work / "test",
                SHARED,
            ),
            DetectConfig(),
        ),
        "more_test_scenes": (
            dm.eval_scenes(
                synth.gtsdb_backgrounds(SHARED.gtsdb, numbers[: args.extra_test_scenes]),
                model.catalogue,
                dm.TEST_SEED + 1,
                args.work / "test-more",
                SHARED,
            ),
            DetectConfig(),
        ),
        "real_gtsdb_267": (dm.real_267_images(SHARED), dm.GTSDB_DETECT),
        "sample_tour": (dm.tour_frames(REPO / "sample_tours" / "synthetic-ride"), DetectConfig()),
    }
    report: dict[str, Any] = {
        "command": command,
        "git_revision": git_revision(),
        "model": str(args.model or "shipped"),
        "gate": {"threshold": model.gate.threshold, **model.gate.metadata},
        "trained_by": model.gate.metadata.get("command") or model.provenance.get("command"),
        **{name: compare(model, images, cfg) for name, (images, cfg) in sets.items()},
        "wall_s": round(time.time() - started),
    }
    (HERE / "gate.json").write_text(json.dumps(finite(report), indent=2) + "\n")
    (HERE / "gate.md").write_text(markdown(report))
    print(markdown(report))
    return 0


def markdown(r: dict[str, Any]) -> str:
    g = r["gate"]
    lines = [
        "# The shipped detector's window gate: exact vs gated",
        "",
        f"`{r['command']}` at {r['git_revision']} ({r['wall_s']} s), model {r['model']}. Gate threshold "
        f"{g['threshold']:.3f}: on held-out frames it passes {g['held_out_recall']:.3f} of the positive "
        f"windows and {g['held_out_pass_fraction']:.4f} of all windows. Trained by: `{r['trained_by']}`.",
        "",
        "mAP over every candidate down to t_min; P / R at the model's thresholds t_c; seconds per image on "
        "this machine (exact = every window; gated = the tiled path).",
        "",
        "| set | images | px | exact mAP | gated mAP | Δ | exact P / R | gated P / R | windows passed "
        "| s exact | s gated |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in ("default_model_test", "more_test_scenes", "real_gtsdb_267", "sample_tour"):
        c = r[name]
        e, q = c["exact"], c["gated"]
        lines.append(
            f"| {name} | {e['n_images']} | {c['image_px'][1]}×{c['image_px'][0]} | {e['map']:.4f} | "
            f"{q['map']:.4f} | {c['map_difference']:+.4f} | {e['precision']:.3f} / {e['recall']:.3f} | "
            f"{q['precision']:.3f} / {q['recall']:.3f} | {c['windows_passed']:.3f} | "
            f"{c['seconds_per_image']['exact']} | {c['seconds_per_image']['gated']} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
