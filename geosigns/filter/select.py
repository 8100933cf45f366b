"""Which frames a mode keeps: the per-tour threshold of ``adaptive``, its floor, and the fallbacks.

``adaptive`` keeps about ``n / target_reduction`` frames of a tour of n, floor included:

1. each frame gets a **score**, the larger of its cues relative to their fixed thresholds
   (``-dv/dt / speed_drop_threshold`` and ``bump_ratio / bump_k``; 1 = where ``motion`` fires);
2. the **floor** puts a frame wherever the rider would otherwise travel more than ``every_m`` metres
   (or ``every_s`` seconds) between kept frames, so no stretch of the ride goes unseen;
3. the rest of the budget goes to the highest scores: the per-tour threshold is the score of the last
   frame taken, i.e. a quantile of the tour's scores. Frames whose cues do not rise at all (score 0)
   are never taken for a cue; if too few frames have a score, frames spread evenly in time fill the
   budget (``time``), which is also all there is on a tour without any cue.

If the floor alone needs more than the budget, the floor wins (the reduction falls short of the target).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from geosigns.geometry import nearest_gap_s


def floor_mask(
    distance_m: np.ndarray,
    time_s: np.ndarray,
    kept: np.ndarray,
    every_m: float | None,
    every_s: float | None,
) -> np.ndarray:
    """Frames to add to ``kept`` so that the tour's first and last frames are kept and no two consecutive
    kept frames are more than ``every_m`` apart along the track or ``every_s`` apart in time (where one
    step between neighbouring frames is longer than that, both sides of it are kept).

    The ends count: only the first frame sees the road before the floor's first frame, only the last
    the road beyond the floor's last (benchmarks/tours before session 24: 3 of the 5 signs that no kept
    frame showed were in frames 0-2 of their tour, and the floor's first frame was frame 3)."""
    n = len(time_s)
    add = np.zeros(n, dtype=bool)
    dist_limit = np.inf if every_m is None else every_m
    time_limit = np.inf if every_s is None else every_s
    if n == 0 or not (np.isfinite(dist_limit) or np.isfinite(time_limit)):  # no floor (unset or inf)
        return add
    add[[0, n - 1]] = ~kept[[0, n - 1]]
    anchor = 0  # the last kept frame (the first frame of the tour is one)
    for i in range(n):
        if kept[i]:
            anchor = i
            continue
        if i + 1 < n and (
            distance_m[i + 1] - distance_m[anchor] > dist_limit or time_s[i + 1] - time_s[anchor] > time_limit
        ):
            add[i], anchor = True, i
    return add


def spread_in_time(time_s: np.ndarray, free: np.ndarray, count: int) -> np.ndarray:
    """``count`` of the ``free`` frames, as evenly spread in time as they allow."""
    chosen = np.zeros(len(time_s), dtype=bool)
    candidates = np.flatnonzero(free)
    if count <= 0 or len(candidates) == 0:
        return chosen
    if count >= len(candidates):
        chosen[candidates] = True
        return chosen
    t = time_s[candidates]
    targets = t[0] + (np.arange(count) + 0.5) * (t[-1] - t[0]) / count
    picks = np.clip(np.searchsorted(t, targets), 0, len(t) - 1)
    before = np.clip(picks - 1, 0, len(t) - 1)
    picks = np.where(np.abs(t[before] - targets) < np.abs(t[picks] - targets), before, picks)
    taken = np.zeros(len(t), dtype=bool)
    taken[picks] = True
    # frames bunched in time give two targets one nearest frame: the rest go, one at a time, to the
    # free frame farthest from every taken one
    gap = nearest_gap_s(t[taken], t)  # the frames are in time order
    for _ in range(count - int(taken.sum())):
        k = int(np.argmax(np.where(taken, -np.inf, gap)))
        taken[k] = True
        gap = np.minimum(gap, np.abs(t - t[k]))
    chosen[candidates[taken]] = True
    return chosen


def adaptive_selection(
    score: np.ndarray,
    distance_m: np.ndarray,
    time_s: np.ndarray,
    budget: int,
    every_m: float | None,
    every_s: float | None,
    thin: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float | None]:
    """(cue frames, floor frames, time-fill frames, per-tour score threshold or None).

    ``score``: the combined cue score per frame (NaN or 0: no cue rose). ``budget``: frames to keep in
    all. ``thin``: de-duplication applied to the cue frames (before the floor is laid).
    """
    n = len(score)
    score = np.nan_to_num(np.asarray(score, dtype=float), nan=0.0)
    order = np.argsort(-score, kind="stable")
    eligible = int((score > 0).sum())

    def cues_of(k: int) -> np.ndarray:
        top = np.zeros(n, dtype=bool)
        top[order[:k]] = True
        return thin(top) if thin is not None else top

    def total(k: int) -> tuple[int, np.ndarray, np.ndarray]:
        cue = cues_of(k)
        floor = floor_mask(distance_m, time_s, cue, every_m, every_s)
        return int(cue.sum() + floor.sum()), cue, floor

    # the most cue frames whose total with the floor they leave needed stays within the budget
    lo, hi = 0, min(budget, eligible)
    best = total(0)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        trial = total(mid)
        if trial[0] <= budget:
            lo, best = mid, trial
        else:
            hi = mid - 1
    kept, cue, floor = best
    threshold = float(score[order[lo - 1]]) if lo > 0 else None
    fill = spread_in_time(time_s, ~(cue | floor), budget - kept)
    return cue, floor, fill, threshold
