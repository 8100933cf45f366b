"""How far the paper's smooth forest→network mapping is from the forest, on real relu3 features.

Uses the example features that ``run.py`` caches in its ``--cache`` folder (default /tmp/gtsdb10-cache):
``examples.npz`` (relu3, a run with ``--no-colour``) or ``examples-colour.npz`` (relu3 + colour cells, the
default since session 4; the mapping does not care which features the forest splits):
a 50-tree forest on the 150 target crops + 2,000 background patches; held out: the 564 non-target GTSRB
crops and every fifth jittered target crop. Writes smooth.json (grid rows: c01, c12, max |Δp|, mean |Δp|,
share of identical argmax).

    python benchmarks/gtsdb10/smooth.py [CACHE_DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from geosigns.detect.forest import ForestConfig, ForestNet, forest_to_arrays, train_forest
from geosigns.provenance import git_revision

HERE = Path(__file__).resolve().parent


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cache", nargs="?", type=Path, default=Path("/tmp/gtsdb10-cache"))
    cache = parser.parse_args().cache
    found = [cache / name for name in ("examples.npz", "examples-colour.npz") if (cache / name).exists()]
    if not found:
        print(f"skip: no examples.npz or examples-colour.npz in {cache}; run benchmarks/gtsdb10/run.py first")
        return 0
    torch.set_num_threads(1)
    data = np.load(found[0])
    x = np.concatenate([data["shot"], data["bg"]])
    target = np.unique(data["shot_labels"], return_inverse=True)[1]
    y = np.concatenate([target, np.full(len(data["bg"]), 10)])
    forest = train_forest(x, y, ForestConfig(n_trees=50, seed=0))
    net = ForestNet(forest_to_arrays(forest, 11))
    held_out = np.concatenate([data["other"], data["aug"][::5]])
    columns = torch.from_numpy(np.ascontiguousarray(held_out.T))
    exact = net(columns).numpy()
    out = {
        "exact_vs_sklearn_max_abs": float(np.abs(exact - forest.predict_proba(held_out)).max()),
        "examples": found[0].name,
        "git_revision": git_revision(),
        "n": len(held_out),
        "feature_p50": float(np.median(held_out)),
        "feature_p99": float(np.quantile(held_out, 0.99)),
        "grid": [],
    }
    for c01 in (1, 10, 100, 1000):
        for c12 in (1, 10, 100, 1000):
            smooth = net.smooth(columns, c01, c12).numpy()
            diff = np.abs(smooth - exact)
            same = float((smooth.argmax(1) == exact.argmax(1)).mean())
            out["grid"].append(
                [c01, c12, round(float(diff.max()), 4), round(float(diff.mean()), 5), round(same, 4)]
            )
    (HERE / "smooth.json").write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
