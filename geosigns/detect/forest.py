"""Random forest on CNN^F features and its mapping to a network (paper §III-B, §III-C).

The forest is trained with scikit-learn and then kept only as plain arrays (:class:`ForestArrays`), so a
model file never holds a pickled Python object. Two evaluations of those arrays exist:

* **exact** (the default): every tree is descended for every sample (or feature-map position) by a
  compiled numba loop, on both cores. Every split reads exactly one feature, and the result
  equals ``RandomForestClassifier.predict_proba``. This is the paper's network with a hard step instead of
  tanh/sigmoid: the split neurons are the comparisons, the leaf neurons the reached leaf, and the output layer
  the averaged leaf votes (c23 = 1/T).
* **smooth**: the paper's two-hidden-layer network (Sethi / Welbl): split layer ``tanh(c01·x_f − c01·θ)``,
  leaf layer ``sigmoid(Σ ±c12·a_s − c12·(|P(l)| − 1))`` as a sparse matrix over the path splits, vote layer
  ``c23 · y_l`` with c23 = 1/T. It approaches the exact output as c01 and c12 grow.

scikit-learn routes ``x <= θ`` to the left child, the paper ``x < θ``; the arrays keep scikit-learn's rule so
the exact mode reproduces the trained forest bit for bit (the two differ only on ties).
"""

from __future__ import annotations

import itertools
import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np
import torch

if TYPE_CHECKING:  # scikit-learn costs 2 s of import, and only training needs it
    from sklearn.ensemble import RandomForestClassifier

log = logging.getLogger(__name__)

_LEAF = -1  # scikit-learn's marker in children_left / children_right


@dataclass(frozen=True)
class ForestConfig:
    """Forest hyper-parameters; ``class_weight="balanced_subsample"`` keeps 15 positives from drowning."""

    n_trees: int = 100
    max_depth: int | None = None
    min_samples_leaf: int = 1
    max_features: str | float = "sqrt"
    class_weight: str | None = None
    seed: int = 0
    n_jobs: int = 1


@dataclass(frozen=True)
class ForestArrays:
    """A trained forest as flat arrays over all nodes of all trees (tree t owns nodes roots[t]..).

    ``left``/``right`` are global node indices; a leaf points to itself and has threshold +inf, so a
    descent from the roots ends in a leaf for every sample (the loop stops when every sample sits on one;
    ``depth``, the deepest tree's, is kept as a record). ``leaf_index`` maps a node
    to its row in ``leaf_votes`` (-1 for split nodes); ``leaf_votes`` rows are class fractions summing to 1.
    """

    feature: np.ndarray  # (n_nodes,) int64, feature read by the split (0 for leaves)
    threshold: np.ndarray  # (n_nodes,) float32, go left iff x <= threshold
    left: np.ndarray  # (n_nodes,) int64
    right: np.ndarray  # (n_nodes,) int64
    leaf_index: np.ndarray  # (n_nodes,) int64
    leaf_votes: np.ndarray  # (n_leaves, n_classes) float32
    roots: np.ndarray  # (n_trees,) int64
    depth: int
    n_features: int

    @property
    def n_trees(self) -> int:
        return len(self.roots)

    @property
    def n_classes(self) -> int:
        return int(self.leaf_votes.shape[1])

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Named arrays for a model file (``depth``/``n_features`` ride along as 1-element arrays)."""
        return {
            "feature": self.feature,
            "threshold": self.threshold,
            "left": self.left,
            "right": self.right,
            "leaf_index": self.leaf_index,
            "leaf_votes": self.leaf_votes,
            "roots": self.roots,
            "depth": np.array([self.depth], dtype=np.int64),
            "n_features": np.array([self.n_features], dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> ForestArrays:
        """Inverse of :meth:`to_arrays`; checks that every index stays inside the arrays and that every
        path from a root reaches a leaf."""
        forest = cls(
            feature=np.asarray(arrays["feature"], dtype=np.int64),
            threshold=np.asarray(arrays["threshold"], dtype=np.float32),
            left=np.asarray(arrays["left"], dtype=np.int64),
            right=np.asarray(arrays["right"], dtype=np.int64),
            leaf_index=np.asarray(arrays["leaf_index"], dtype=np.int64),
            leaf_votes=np.asarray(arrays["leaf_votes"], dtype=np.float32),
            roots=np.asarray(arrays["roots"], dtype=np.int64),
            depth=int(np.asarray(arrays["depth"]).reshape(-1)[0]),
            n_features=int(np.asarray(arrays["n_features"]).reshape(-1)[0]),
        )
        n = len(forest.feature)
        sizes = {len(a) for a in (forest.threshold, forest.left, forest.right, forest.leaf_index)}
        if sizes != {n} or forest.leaf_votes.ndim != 2:
            raise ValueError("forest arrays have inconsistent lengths")
        for name, idx, bound in (
            ("left", forest.left, n),
            ("right", forest.right, n),
            ("roots", forest.roots, n),
            ("feature", forest.feature, forest.n_features),
            ("leaf_index", forest.leaf_index[forest.leaf_index >= 0], len(forest.leaf_votes)),
        ):
            if len(idx) and (idx.min() < 0 or idx.max() >= bound):
                raise ValueError(f"forest array {name} points outside the forest")
        # A split's children come after it (scikit-learn's order): every descent ends in a leaf, so a
        # damaged or hostile file cannot make the compiled loop run forever.
        node = np.arange(n)
        split = forest.leaf_index < 0
        if (forest.left[split] <= node[split]).any() or (forest.right[split] <= node[split]).any():
            raise ValueError("forest arrays have a split whose child does not follow it (a cycle)")
        return forest


def train_forest(features: np.ndarray, labels: np.ndarray, config: ForestConfig) -> RandomForestClassifier:
    """Fit scikit-learn's forest on (N, D) feature vectors and integer labels 0..C-1."""
    from sklearn.ensemble import RandomForestClassifier

    forest = RandomForestClassifier(
        n_estimators=config.n_trees,
        max_depth=config.max_depth,
        min_samples_leaf=config.min_samples_leaf,
        max_features=config.max_features,
        class_weight=config.class_weight,
        random_state=config.seed,
        n_jobs=config.n_jobs,
    )
    forest.fit(features.astype(np.float32), labels)
    return forest


def _threshold_float32(threshold: np.ndarray) -> np.ndarray:
    """The largest float32 <= each float64 threshold: for float32 x, x <= t32 exactly when x <= t64."""
    t32 = threshold.astype(np.float32)
    too_big = t32.astype(np.float64) > threshold
    t32[too_big] = np.nextafter(t32[too_big], np.float32(-np.inf))
    return t32


def forest_to_arrays(forest: RandomForestClassifier, n_classes: int | None = None) -> ForestArrays:
    """Flatten a fitted forest; votes are scattered to columns ``forest.classes_`` of ``n_classes``."""
    n_classes = int(forest.classes_.max()) + 1 if n_classes is None else n_classes
    columns = np.asarray(forest.classes_, dtype=np.int64)
    feature, threshold, left, right, leaf_index, votes, roots = [], [], [], [], [], [], []
    offset = n_leaves = depth = 0
    for est in forest.estimators_:
        tree = est.tree_
        n = tree.node_count
        ids = np.arange(n, dtype=np.int64)
        is_leaf = tree.children_left == _LEAF
        feature.append(np.where(is_leaf, 0, tree.feature).astype(np.int64))
        th = _threshold_float32(tree.threshold)
        th[is_leaf] = np.inf
        threshold.append(th)
        left.append(np.where(is_leaf, ids, tree.children_left) + offset)
        right.append(np.where(is_leaf, ids, tree.children_right) + offset)
        li = np.full(n, -1, dtype=np.int64)
        li[is_leaf] = n_leaves + np.arange(int(is_leaf.sum()))
        leaf_index.append(li)
        value = tree.value[is_leaf, 0, :]
        value = value / value.sum(axis=1, keepdims=True)
        full = np.zeros((len(value), n_classes), dtype=np.float64)
        full[:, columns] = value
        votes.append(full.astype(np.float32))
        roots.append(offset)
        offset += n
        n_leaves += int(is_leaf.sum())
        depth = max(depth, int(tree.max_depth))
    return ForestArrays(
        feature=np.concatenate(feature),
        threshold=np.concatenate(threshold),
        left=np.concatenate(left),
        right=np.concatenate(right),
        leaf_index=np.concatenate(leaf_index),
        leaf_votes=np.concatenate(votes),
        roots=np.asarray(roots, dtype=np.int64),
        depth=depth,
        n_features=int(forest.n_features_in_),
    )


@numba.njit(cache=True, nogil=True)
def _descend(
    rows: np.ndarray,
    code: np.ndarray,
    threshold: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    roots: np.ndarray,
    leaf_votes: np.ndarray,
    max_votes: np.ndarray,
    need: np.ndarray,
    check_trees: int,
    out: np.ndarray,
    start: int,
    stop: int,
) -> None:  # pragma: no cover - compiled; tested through ForestNet
    """out[p] = mean leaf votes of row p, for rows start..stop.

    ``code`` is the split's feature, or -1 - leaf row for a leaf, so one load tells both. Rows are taken
    in blocks of 64 and each tree walks the whole block before the next tree: the tree's few kilobytes
    of nodes stay in L1 while 64 independent descents overlap their memory latency (3-4x faster than
    all trees per row). Releases the GIL, so callers run several calls on threads; numba's own parallel
    layer (GNU OpenMP) is avoided because it kills processes forked after it ran (dask, multiprocessing).

    Early stop: every ``check_trees`` trees (0: never, the exact mean of every row), a row whose every
    class c is sure to end below ``need[p, c]`` (votes so far plus the most the remaining trees can give,
    ``max_votes[t, c]`` summed from tree t on) stops; its output is then its partial mean, below
    ``need`` like the full one.
    """
    n_trees = len(roots)
    n_classes = leaf_votes.shape[1]
    active = np.empty(_BLOCK_ROWS, dtype=np.int64)
    for b0 in range(start, stop, _BLOCK_ROWS):
        b1 = min(b0 + _BLOCK_ROWS, stop)
        n_active = b1 - b0
        for i in range(n_active):
            active[i] = b0 + i
        for t in range(n_trees):
            root = roots[t]
            for i in range(n_active):
                p = active[i]
                node = root
                c = code[node]
                while c >= 0:
                    node = left[node] if rows[p, c] <= threshold[node] else right[node]
                    c = code[node]
                leaf = -1 - c
                for k in range(n_classes):
                    out[p, k] += leaf_votes[leaf, k]
            if check_trees > 0 and (t + 1) % check_trees == 0 and t + 1 < n_trees:
                kept = 0
                for i in range(n_active):
                    p = active[i]
                    hopeless = True
                    for k in range(n_classes):
                        if (out[p, k] + max_votes[t + 1, k]) / n_trees >= need[p, k] - 1e-6:
                            hopeless = False
                            break
                    if not hopeless:
                        active[kept] = p
                        kept += 1
                n_active = kept
    for p in range(start, stop):
        for k in range(n_classes):
            out[p, k] /= n_trees


_BLOCK_ROWS = 64
_CHECK_TREES = 10
_ROWS_PER_TASK = 4096
"""Rows per thread task: small enough to balance two cores, large enough that dispatch is negligible."""


def _threads() -> int:
    """As many forest threads as torch uses for convolutions (dask workers set 1)."""
    return max(1, torch.get_num_threads())


class ForestNet(torch.nn.Module):
    """The forest as a torch module over feature columns: ``forward(x (D, P)) -> probabilities (P, C)``.

    ``x`` is feature-major so that a feature map (D, H, W) reshaped to (D, H·W) is its input; the exact
    mode transposes it once so that each position's vector is contiguous for the descent. Each split reads
    its one feature, never a dense D×splits product.
    """

    feature: torch.Tensor
    threshold: torch.Tensor
    leaf_votes: torch.Tensor

    def __init__(self, forest: ForestArrays) -> None:
        super().__init__()
        self.forest = forest
        for name in ("feature", "threshold", "leaf_votes"):  # what the smooth network reads as tensors
            self.register_buffer(name, torch.from_numpy(np.ascontiguousarray(getattr(forest, name))))
        self._smooth: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        is_leaf = forest.leaf_index >= 0
        self._code = np.where(is_leaf, -1 - forest.leaf_index, forest.feature).astype(np.int32)
        self._left = forest.left.astype(np.int32)
        self._right = forest.right.astype(np.int32)
        self._roots = forest.roots.astype(np.int32)
        self._threshold = np.ascontiguousarray(forest.threshold, dtype=np.float32)
        self._votes = np.ascontiguousarray(forest.leaf_votes, dtype=np.float32)
        # the most votes trees t.. can still give each class: the early stop's bound
        best = np.zeros((forest.n_trees + 1, forest.n_classes), dtype=np.float64)
        ends = [*forest.roots[1:], len(forest.feature)]
        for t, (a, b) in enumerate(zip(forest.roots, ends, strict=True)):
            leaves = forest.leaf_index[a:b]
            best[t] = forest.leaf_votes[leaves[leaves >= 0]].max(axis=0)
        self._max_votes = np.ascontiguousarray(np.cumsum(best[::-1], axis=0)[::-1], dtype=np.float32)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Exact forest probabilities (P, C) of the feature columns x (D, P)."""
        return torch.from_numpy(self.predict_rows(x.detach().cpu().numpy().T))

    def predict_rows(self, rows: np.ndarray, need: np.ndarray | None = None) -> np.ndarray:
        """Exact forest probabilities (P, C) of feature rows (P, D), on :func:`_threads` threads.

        With ``need`` (P, C), a row whose forest probability is sure to stay below ``need`` for every
        class stops early and reports a partial mean that is below ``need`` too: exact for every row
        that can reach it, cheaper for the rest (most of an image, for a detector's t_min)."""
        rows = np.ascontiguousarray(rows, dtype=np.float32)
        n_classes = self.forest.n_classes
        check_trees = 0 if need is None else _CHECK_TREES
        need = (
            np.zeros((1, n_classes), np.float32) if need is None else np.ascontiguousarray(need, np.float32)
        )
        out = np.zeros((len(rows), n_classes), dtype=np.float32)
        edges = [*range(0, len(rows), _ROWS_PER_TASK), len(rows)]
        tasks = list(itertools.pairwise(edges))
        args = (
            *(self._code, self._threshold, self._left, self._right, self._roots, self._votes),
            *(self._max_votes, need, check_trees, out),
        )
        threads = min(_threads(), len(tasks))
        if threads <= 1:
            for a, b in tasks:
                _descend(rows, *args, a, b)
        else:
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(lambda ab: _descend(rows, *args, ab[0], ab[1]), tasks))
        return out

    def _smooth_layers(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Split node ids, the sparse leaf×split path matrix (±1) and |P(l)| per leaf."""
        if self._smooth is None:
            f = self.forest
            is_split = f.leaf_index < 0
            split_ids = np.flatnonzero(is_split)
            split_col = np.full(len(f.feature), -1, dtype=np.int64)
            split_col[split_ids] = np.arange(len(split_ids))
            rows, cols, signs = [], [], []
            path_len = np.zeros(len(f.leaf_votes), dtype=np.int64)
            # Walk every tree from its root, carrying the path (split column, direction) down to each leaf.
            for root in f.roots:
                stack: list[tuple[int, list[tuple[int, float]]]] = [(int(root), [])]
                while stack:
                    node, path = stack.pop()
                    if not is_split[node]:
                        leaf = int(f.leaf_index[node])
                        path_len[leaf] = len(path)
                        for col, sign in path:
                            rows.append(leaf)
                            cols.append(col)
                            signs.append(sign)
                        continue
                    col = int(split_col[node])
                    stack.append((int(f.left[node]), [*path, (col, -1.0)]))
                    stack.append((int(f.right[node]), [*path, (col, 1.0)]))
            path_matrix = torch.sparse_coo_tensor(
                torch.tensor(np.array([rows, cols]), dtype=torch.int64),
                torch.tensor(signs, dtype=torch.float32),
                size=(len(f.leaf_votes), len(split_ids)),
                check_invariants=True,
            ).coalesce()
            self._smooth = (torch.from_numpy(split_ids), path_matrix, torch.from_numpy(path_len).float())
        return self._smooth

    def smooth(self, x: torch.Tensor, c01: float, c12: float) -> torch.Tensor:
        """The paper's tanh/sigmoid network (c23 = 1/T) on feature columns x (D, P): (P, C)."""
        split_ids, path, path_len = self._smooth_layers()
        x_split = x[self.feature[split_ids]]  # each split neuron reads its one feature: (S, P)
        h1 = torch.tanh(c01 * x_split - c01 * self.threshold[split_ids].view(-1, 1))
        h2 = torch.sigmoid(c12 * torch.sparse.mm(path, h1) - (c12 * (path_len - 1)).view(-1, 1))
        return (h2.T @ self.leaf_votes) / self.forest.n_trees
