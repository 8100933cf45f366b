"""Patch classification with background, the smooth forest→network mapping's error, and speed (§VI-B, VI-D).

Needs the models written by ``benchmarks/gtsdb10/run.py`` (model/ and model-paper/) and ``../shared``.

    python benchmarks/gtsdb10/extras.py

writes extras.json. Patches: every target-class box of the GTSDB validation and test images of run.py
(never used for training) plus 2,000 random background windows from the test images (away from all boxes).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from geosigns.train.synth import gtsdb_boxes, read_gtsdb_boxes

HERE = Path(__file__).resolve().parent
GTSDB = HERE.parents[1] / ".." / "shared" / "data" / "gtsdb"
SEED = 0


def image_path(n: int) -> Path:
    return GTSDB / f"{n:05d}.jpg"


def main() -> int:
    if not (GTSDB / "gt.txt").exists() or not (HERE / "model").exists():
        print("skip: needs ../shared and the models of benchmarks/gtsdb10/run.py")
        return 0
    torch.set_num_threads(2)
    from geosigns.detect.crops import crop_window
    from geosigns.detect.fcn import feature_maps
    from geosigns.detect.features import PATCH_PX, SIGN_FRACTION
    from geosigns.detect.model import load_model
    from geosigns.train.detector import patch_features
    from geosigns.train.examples import read_image, sample_background
    from geosigns.train.gtsrb import crop_sign

    results = json.loads((HERE / "results.json").read_text())
    images = results["split"]["validation_images"] + results["split"]["test_images"]
    targets = sorted(int(c) for c in next(iter(results["variants"].values()))["test_AP"])
    gt = read_gtsdb_boxes(GTSDB / "gt.txt")
    crops, classes = [], []
    for n in images:
        xyxy, ids = gtsdb_boxes(gt, n, targets)
        if len(ids):
            image = read_image(image_path(n))
        for (x1, y1, x2, y2), c in zip(xyxy, ids, strict=True):  # crop_sign takes inclusive ROIs
            crops.append(crop_sign(image, (x1, y1, x2 - 1, y2 - 1), PATCH_PX, SIGN_FRACTION))
            classes.append(str(c))
    signs = np.stack(crops)
    test = results["split"]["test_images"]
    rng = np.random.default_rng(SEED)
    background = sample_background(
        [image_path(n) for n in test], 2000, rng, {image_path(n): gtsdb_boxes(gt, n)[0] for n in test}
    )
    truth = np.concatenate([np.array(classes, object), ["background"] * len(background)])
    out: dict = {"n_sign_patches": len(signs), "n_background_patches": len(background), "models": {}}
    for name in ("model-paper", "model"):
        model = load_model(HERE / name)
        x = patch_features(model.feature_net, np.concatenate([signs, background.patches]), model.colour_cells)
        columns = torch.from_numpy(np.ascontiguousarray(x.T)).reshape(x.shape[1], -1, 1)
        with torch.no_grad():
            probs = model.net.classify_features(columns)[:, :, 0].T.numpy()
        predicted = np.array(model.classes)[probs.argmax(axis=1)]
        predicted[predicted == "other"] = "background"  # "not a target sign" either way
        correct = predicted == truth
        out["models"][name] = {
            "variant": model.provenance.get("variant", "paper"),
            "accuracy": float(correct.mean()),
            "accuracy_signs": float(correct[: len(signs)].mean()),
            "accuracy_background": float(correct[len(signs) :].mean()),
        }
        if name == "model-paper":
            out["smooth_mapping"] = smooth_errors(model, x, probs)

    out["speed"] = speed(load_model(HERE / "model-paper"), crop_window, feature_maps)
    out["speed"]["fcn_default_s"] = fcn_seconds(load_model(HERE / "model"), feature_maps)
    out["load_average"] = os.getloadavg()
    (HERE / "extras.json").write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))
    return 0


def smooth_errors(model, x: np.ndarray, exact: np.ndarray) -> list[dict]:  # type: ignore[no-untyped-def]
    """How far the paper's tanh/sigmoid network is from the exact forest, for a grid of constants."""
    columns = torch.from_numpy(np.ascontiguousarray(x.T))
    rows = []
    for c01 in (1.0, 10.0, 100.0, 1000.0):
        for c12 in (1.0, 10.0, 100.0, 1000.0):
            with torch.no_grad():
                smooth = model.net.forest.smooth(columns, c01, c12).numpy()
            diff = np.abs(smooth - exact)
            rows.append(
                {
                    "c01": c01,
                    "c12": c12,
                    "max_abs": float(diff.max()),
                    "mean_abs": float(diff.mean()),
                    "same_argmax": float((smooth.argmax(1) == exact.argmax(1)).mean()),
                }
            )
    return rows


def fcn_seconds(model, feature_maps) -> float:  # type: ignore[no-untyped-def]
    """Seconds per 1080×1920 image at 8 scales through one model's whole network (features + classifier)."""
    image = np.random.default_rng(0).integers(0, 256, (1080, 1920, 3), dtype=np.uint8)
    started = time.perf_counter()
    with torch.no_grad():
        for m in feature_maps(model.net.features, image, [1 / 1.3**k for k in range(8)]):
            model.net.classify_features(torch.from_numpy(m.values))
    return time.perf_counter() - started


def speed(model, crop_window, feature_maps) -> dict:  # type: ignore[no-untyped-def]
    """Seconds per 1080×1920 image at 8 scales: the FCN, and the patch-wise forest extrapolated."""
    from sklearn.ensemble import RandomForestClassifier

    from geosigns.detect.features import output_size

    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (1080, 1920, 3), dtype=np.uint8)
    scales = [1 / 1.3**k for k in range(8)]
    started = time.perf_counter()
    maps = feature_maps(model.net.features, image, scales)
    features_s = time.perf_counter() - started
    with torch.no_grad():
        for m in maps:
            model.net.classify_features(torch.from_numpy(m.values))
    fcn_s = time.perf_counter() - started
    windows = sum(output_size(round(1080 * s)) * output_size(round(1920 * s)) for s in scales)
    # patch-wise: cut the window, run CNN^F on it, then scikit-learn's forest on its one feature vector
    x = rng.normal(size=(500, 128)).astype(np.float32)
    forest = RandomForestClassifier(n_estimators=model.forest.n_trees, random_state=0).fit(
        x, np.arange(500) % 11
    )
    from geosigns.detect.fcn import FcnFeatures
    from geosigns.detect.features import preprocess

    body = FcnFeatures(model.feature_net)
    n = 100
    started = time.perf_counter()
    for i in range(n):
        patch = crop_window(image, (4 * i, 8, 4 * i + 32, 40))
        forest.predict_proba(body(preprocess(patch[None])).flatten(1).numpy())
    per_patch_s = (time.perf_counter() - started) / n
    return {
        "image_px": [1080, 1920],
        "scales": len(scales),
        "windows": windows,
        "fcn_s": fcn_s,
        "fcn_features_s": features_s,
        "patchwise_s_per_window": per_patch_s,
        "patchwise_s_extrapolated": per_patch_s * windows,
        "threads": torch.get_num_threads(),
    }


if __name__ == "__main__":
    sys.exit(main())
