"""The forest as arrays and as a network: exact mode equals scikit-learn, smooth mode approaches it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from geosigns.detect.forest import ForestArrays, ForestConfig, ForestNet, forest_to_arrays, train_forest


def _data(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.maximum(rng.normal(size=(1200, 128)), 0).astype(np.float32)  # relu-like
    y = ((x[:, 0] > 0.5).astype(int) + 2 * (x[:, 7] > x[:, 9])) % 4
    return x, y


def _proba(forest, x: np.ndarray, n_classes: int) -> np.ndarray:
    out = np.zeros((len(x), n_classes))
    out[:, forest.classes_] = forest.predict_proba(x)
    return out


@pytest.mark.parametrize("class_weight", [None, "balanced_subsample"])
def test_exact_mode_reproduces_predict_proba_on_held_out_features(class_weight: str | None) -> None:
    x, y = _data()
    forest = train_forest(x[:800], y[:800], ForestConfig(n_trees=30, class_weight=class_weight))
    net = ForestNet(forest_to_arrays(forest, n_classes=5))  # one column more than seen: stays zero
    held_out = x[800:]
    got = net(torch.from_numpy(np.ascontiguousarray(held_out.T))).numpy()
    want = _proba(forest, held_out, 5)
    assert np.abs(got - want).max() <= 1e-5
    assert np.allclose(got.sum(axis=1), 1.0, atol=1e-5)
    assert (got[:, 4] == 0).all()


def test_ties_at_thresholds_follow_scikit_learn() -> None:
    """Thresholds are float64 in scikit-learn; the float32 copies must route x == t32 the same way."""
    x, y = _data(1)
    forest = train_forest(x, y, ForestConfig(n_trees=5))
    arrays = forest_to_arrays(forest)
    split = np.flatnonzero(arrays.leaf_index < 0)[:50]
    probes = np.repeat(x[:50], 1, axis=0).copy()
    for row, node in enumerate(split):  # put a sample exactly on a split's float32 threshold
        probes[row, arrays.feature[node]] = arrays.threshold[node]
    got = ForestNet(arrays)(torch.from_numpy(np.ascontiguousarray(probes.T))).numpy()
    assert np.abs(got - _proba(forest, probes, 4)).max() <= 1e-6


def test_arrays_round_trip_and_reject_bad_indices() -> None:
    x, y = _data()
    arrays = forest_to_arrays(train_forest(x, y, ForestConfig(n_trees=3)))
    again = ForestArrays.from_arrays(arrays.to_arrays())
    assert again.depth == arrays.depth and again.n_features == 128
    np.testing.assert_array_equal(again.left, arrays.left)
    broken = arrays.to_arrays()
    broken["left"] = broken["left"].copy()
    broken["left"][0] = len(broken["left"]) + 5
    with pytest.raises(ValueError, match="left"):
        ForestArrays.from_arrays(broken)
    cycle = arrays.to_arrays()
    cycle["right"] = cycle["right"].copy()
    cycle["right"][cycle["roots"][0]] = cycle["roots"][0]  # a root split that loops onto itself
    with pytest.raises(ValueError, match="cycle"):
        ForestArrays.from_arrays(cycle)


def test_smooth_mode_approaches_exact_as_constants_grow() -> None:
    x, y = _data()
    forest = train_forest(x[:800], y[:800], ForestConfig(n_trees=10))
    net = ForestNet(forest_to_arrays(forest))
    columns = torch.from_numpy(np.ascontiguousarray(x[800:].T))
    exact = net(columns).numpy()
    errors = [
        np.abs(net.smooth(columns, c01, c12).numpy() - exact).mean()
        for c01, c12 in [(1, 1), (100, 10), (1e4, 100)]
    ]
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-3


def test_threaded_descent_equals_one_thread_and_scikit_learn(monkeypatch: pytest.MonkeyPatch) -> None:
    """Rows are split into tasks on threads: every row is scored once, bit for bit as on one thread."""
    x, y = _data(2)
    forest = train_forest(x[:600], y[:600], ForestConfig(n_trees=20))
    net = ForestNet(forest_to_arrays(forest))
    rows = np.tile(x, (8, 1))[:9001]  # three tasks of 4096 rows, the last one short
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)
    threaded = net.predict_rows(rows)
    monkeypatch.setattr(torch, "get_num_threads", lambda: 1)
    single = net.predict_rows(rows)
    assert np.array_equal(threaded, single)
    assert np.abs(threaded - _proba(forest, rows, 4)).max() <= 1e-5
