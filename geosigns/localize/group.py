"""Which sightings are one sign (fusion step 1).

Observations are compared pairwise in a local metric plane (azimuthal equidistant,
centred on the data): two sightings may belong to one sign when their classes are equal or one is a
part of the other (the bicycle of DE:237 inside DE:240), their rays to the sign point the same way
(within ``max_facing_diff_deg``: a sign shows its face to one side; a rider turning at the sign changes
the camera heading more than the rays), they are not two separate boxes of one frame (a part's box
nested in its sign's is not separate), and their single-view points are within ``cluster_gate``
standard deviations. The deviation combines the distance and bearing errors of both sightings with the
GPS error *difference* between them: near zero for frames a second apart (correlated Gauss–Markov
error). Complete-linkage clustering inside each connected group keeps every pair of a sign's sightings
mutually consistent; tiny groups then join the sign their rays point at or whose track they interrupt;
signs of different passes (other tours, or the same tour minutes later) are matched afterwards on
fitted positions, by their mean pair (:func:`merge_passes`); and two groups the detector named by
two classes of one post, or a sign and its part nested in a frame, become one (:func:`merge_class_flips`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from geosigns.config import LocalizeConfig
from geosigns.geometry import angle_diff_deg, circular_mean_deg, nearest_gap_s
from geosigns.localize.fit import SignFit
from geosigns.localize.sightings import Sightings, are_nested, box_iou

_NO_LINK = 1e6  # "distance" of a pair that must not share a sign


def group_sightings(s: Sightings, compatible: np.ndarray, cfg: LocalizeConfig) -> np.ndarray:
    """Label each sighting with its sign within its tour (0..k-1)."""
    if len(s.distance_m) == 0:
        return np.zeros(0, dtype=int)
    max_var = 2.0 * _measurement_var(s, cfg).max() + 2.0 * (s.gps_sigma_m.max() ** 2)
    return _cluster(
        s.point_xy,
        cfg.cluster_gate * float(np.sqrt(max_var)),
        lambda i, j: _pair_distance(s, i, j, compatible, cfg),
        cfg.cluster_gate,
    )


def _measurement_var(s: Sightings, cfg: LocalizeConfig) -> np.ndarray:
    """Per-axis variance of a single-view point from its distance and bearing errors."""
    rel = cfg.distance_sigma_rel**2 + np.radians(cfg.bearing_sigma_deg) ** 2
    return rel * s.distance_m**2 / 2.0


def _gps_difference_var(s: Sightings, i: np.ndarray, j: np.ndarray, cfg: LocalizeConfig) -> np.ndarray:
    """Per-axis variance of the GPS error difference between sightings i and j of one tour (Gauss–Markov)."""
    rho = np.exp(-np.abs(s.time_s[i] - s.time_s[j]) / cfg.gps_correlation_s)
    return (s.gps_sigma_m[i] ** 2 + s.gps_sigma_m[j] ** 2) * (1.0 - rho)


def _pair_distance(
    s: Sightings, i: np.ndarray, j: np.ndarray, compatible: np.ndarray, cfg: LocalizeConfig
) -> np.ndarray:
    """Normalized distance between single-view points of one tour; ``_NO_LINK`` where they cannot be one sign.

    Tours are kept apart here: their signs are matched afterwards by :func:`merge_passes`, on fitted
    positions, where the GPS errors of whole passes can be compared.
    """
    mvar = _measurement_var(s, cfg)
    var = mvar[i] + mvar[j] + _gps_difference_var(s, i, j, cfg)
    dist = np.linalg.norm(s.point_xy[i] - s.point_xy[j], axis=1) / np.sqrt(var)
    forbidden = (
        (s.tour[i] != s.tour[j])
        | ~compatible[s.class_code[i], s.class_code[j]]
        | (angle_diff_deg(s.ray_deg[i], s.ray_deg[j]) > cfg.max_facing_diff_deg)
        | (
            (s.file[i] == s.file[j])
            & (box_iou(s.box_xyxy[i], s.box_xyxy[j]) < 0.5)
            & ~are_nested(s, i, j, compatible)
        )
    )
    return np.where(forbidden, _NO_LINK, dist)


def _cluster(
    points_xy: np.ndarray,
    radius_m: float,
    distance: Callable[[np.ndarray, np.ndarray], np.ndarray],
    gate: float,
    method: str = "complete",
) -> np.ndarray:
    """Complete-linkage clusters (every pair within ``gate``; ``method`` "average": the mean pair, a
    pair at ``_NO_LINK`` still keeps two clusters apart) of items whose ``distance`` is gated.

    Only pairs closer than ``radius_m`` can link; clustering runs per connected group of gated pairs,
    which keeps it near-linear in the number of items.
    """
    n = len(points_xy)
    pairs = cKDTree(points_xy).query_pairs(radius_m, output_type="ndarray")
    linked = pairs[distance(pairs[:, 0], pairs[:, 1]) <= gate]
    graph = coo_matrix((np.ones(len(linked)), (linked[:, 0], linked[:, 1])), shape=(n, n))
    _, component = connected_components(graph, directed=False)
    labels = np.full(n, -1, dtype=int)
    next_label = 0
    for comp in np.unique(component):
        members = np.flatnonzero(component == comp)
        if len(members) <= 2:  # a single item, or a pair that passed the gate
            labels[members] = next_label
            next_label += 1
            continue
        ii, jj = np.triu_indices(len(members), k=1)
        condensed = distance(members[ii], members[jj])  # triu order = condensed order
        sub = fcluster(linkage(condensed, method=method), t=gate, criterion="distance")
        labels[members] = next_label + sub - 1
        next_label += int(sub.max())
    return labels


def absorb_strays(
    s: Sightings,
    labels: np.ndarray,
    centres: dict[int, np.ndarray],
    part_of: np.ndarray,
    cfg: LocalizeConfig,
) -> np.ndarray:
    """Move the sightings of tiny groups into a bigger group of the same tour that they belong to.

    A stray may join a group of its own class or of a class it is part of (``part_of``).
    Two cues, either suffices: the stray's rays point at the bigger group's sign (ahead of the camera,
    not on the ray's line behind it) at a plausible distance (a box cut too small or too large slides
    the single-view point along its ray), or the stray lies inside one of the bigger group's passes in
    time, its sightings just before and after within the GPS correlation time (a GPS jump or a heading
    spike in the middle of a sign's sightings moves one or two of them far away).
    """
    sizes = np.bincount(labels)
    targets = np.array([k for k in centres if sizes[k] > cfg.max_stray_size], dtype=int)
    out = labels.copy()
    if len(targets) == 0:
        return out
    centre_xy = np.array([centres[k] for k in targets])
    members = [np.flatnonzero(labels == k) for k in targets]
    target_tour = np.array([s.tour[m[0]] for m in members])
    bracket = _Bracket([s.time_s[m] for m in members])
    bearing_var = np.radians(cfg.bearing_sigma_deg) ** 2
    for k in np.flatnonzero((sizes > 0) & (sizes <= cfg.max_stray_size)):
        idx = np.flatnonzero(labels == k)
        ray = s.point_xy[idx] - s.camera_xy[idx]
        unit = ray / np.linalg.norm(ray, axis=1)[:, None]
        rel = centre_xy[None, :, :] - s.camera_xy[idx][:, None, :]  # (stray, target, 2)
        along = np.linalg.norm(rel, axis=2)
        miss = np.abs(unit[:, None, 0] * rel[..., 1] - unit[:, None, 1] * rel[..., 0])
        ahead = unit[:, None, 0] * rel[..., 0] + unit[:, None, 1] * rel[..., 1] > 0  # not behind the camera
        ratio = s.distance_m[idx][:, None] / along
        score = miss / np.sqrt(bearing_var * along**2 + 2.0 * s.gps_sigma_m[idx][:, None] ** 2)
        on_ray = (
            ahead
            & (score <= cfg.cluster_gate)
            & (ratio <= cfg.max_distance_ratio)
            & (ratio >= 1.0 / cfg.max_distance_ratio)
        ).all(axis=0)
        # inside one pass of the target: its sightings just before and just after the stray's, each
        # within the GPS correlation time (a group of two passes spans minutes of other streets)
        before_s, after_s = bracket.gaps_s(s.time_s[idx].min(), s.time_s[idx].max())
        in_track = (
            (target_tour == s.tour[idx[0]])
            & (before_s <= cfg.gps_correlation_s)
            & (after_s <= cfg.gps_correlation_s)
        )
        for t in np.argsort(score.sum(axis=0)):
            if not (on_ray[t] or in_track[t]):
                continue
            ii, jj = np.repeat(idx, len(members[t])), np.tile(members[t], len(idx))
            if (_pair_distance(s, ii, jj, part_of, cfg) < _NO_LINK).all():
                out[idx] = targets[t]
                break
    return out


class _Bracket:
    """Each target group's sighting times, to find those just before and after a given span at once:
    one sorted array, target k's times shifted into [k·span, (k+1)·span)."""

    def __init__(self, times_s: list[np.ndarray]) -> None:
        self.t0_s = min(float(t.min()) for t in times_s)
        span_s = max(float(t.max()) for t in times_s) - self.t0_s + 1.0
        self.offsets_s = np.arange(len(times_s)) * span_s
        self.keys_s = np.concatenate(
            [np.sort(t - self.t0_s) + o for t, o in zip(times_s, self.offsets_s, strict=True)]
        )
        self.start = np.searchsorted(self.keys_s, self.offsets_s)
        self.stop = np.searchsorted(self.keys_s, self.offsets_s + span_s)

    def gaps_s(self, first_s: float, last_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Per target: seconds from its last sighting before ``first_s`` and to its first after ``last_s``
        (inf where it has none)."""
        first, last = self.offsets_s + (first_s - self.t0_s), self.offsets_s + (last_s - self.t0_s)
        before = np.searchsorted(self.keys_s, first, side="left") - 1
        after = np.searchsorted(self.keys_s, last, side="right")
        gap_before = np.where(before >= self.start, first - self.keys_s[np.clip(before, 0, None)], np.inf)
        gap_after = np.where(
            after < self.stop, self.keys_s[np.clip(after, None, len(self.keys_s) - 1)] - last, np.inf
        )
        return gap_before, gap_after


def merge_passes(
    s: Sightings,
    labels: np.ndarray,
    fits: dict[int, SignFit],
    compatible: np.ndarray,
    cfg: LocalizeConfig,
) -> np.ndarray:
    """Join the signs of different passes that are one physical sign; returns new labels for the sightings.

    Two signs link when their fitted positions agree within ``cluster_gate`` (Mahalanobis, with both
    covariances — which hold each pass's GPS error), their classes are compatible, they face the same
    way, and they were seen on different passes: on different tours, or on one tour more than
    ``gps_correlation_s`` apart (two signs the grouping kept apart within one pass stay apart).
    Clusters join by their mean pair (average linkage; a pair that may not link keeps two clusters
    apart): complete linkage asked every pair of a sign's passes to agree, and among the 496 pairs of
    32 rides some pair lies beyond the gate by chance — 32 rides of benchmarks/localization/season.py's
    routes made 45 signs too many of 191, 14 now (season.md, season-session22.md).
    """
    keys = np.array(sorted(fits))
    if len(keys) < 2:
        return labels
    centre = np.array([fits[k].xy for k in keys])
    cov = np.array([fits[k].cov for k in keys])
    members = [np.flatnonzero(labels == k) for k in keys]
    tour = np.array([s.tour[m[0]] for m in members])
    times_s = [np.sort(s.time_s[m]) for m in members]
    code = np.array([np.bincount(s.class_code[m]).argmax() for m in members])
    ray = np.array([circular_mean_deg(s.ray_deg[m]) for m in members])

    def distance(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        delta = centre[i] - centre[j]
        d2 = np.einsum("ni,nij,nj->n", delta, np.linalg.inv(cov[i] + cov[j]), delta)
        same_tour = tour[i] == tour[j]
        # one pass: some sighting of one within τ of one of the other (spans may interleave: a group
        # of passes 1 and 3 and one of pass 2 are different passes)
        gap_s = np.array(
            [
                nearest_gap_s(times_s[b], times_s[a]).min() if t else np.inf
                for a, b, t in zip(i, j, same_tour, strict=True)
            ]
        )
        forbidden = (
            (same_tour & (gap_s <= cfg.gps_correlation_s))
            | ~compatible[code[i], code[j]]
            | (angle_diff_deg(ray[i], ray[j]) > cfg.max_facing_diff_deg)
        )
        return np.where(forbidden, _NO_LINK, np.sqrt(d2))

    max_sigma = float(np.sqrt(2.0 * np.linalg.eigvalsh(cov).max()))
    group = _cluster(centre, cfg.cluster_gate * max_sigma, distance, cfg.cluster_gate, "average")
    lookup = np.zeros(int(labels.max()) + 1, dtype=int)
    lookup[keys] = group
    return lookup[labels]


def merge_class_flips(
    s: Sightings,
    labels: np.ndarray,
    fits: dict[int, SignFit],
    scores: np.ndarray,
    plate: np.ndarray,
    compatible: np.ndarray,
    nested_pairs: np.ndarray,
    cfg: LocalizeConfig,
) -> np.ndarray:
    """One sign the detector named by two classes becomes one sign; returns new labels.

    Two main-sign groups of different classes join when they face the same way and either
    - their fitted positions are within ``same_post_radius_m`` and no frame shows both (DE:240 in some
      frames, DE:241-30 in others; two panels on one post are seen together), or
    - a frame shows them as a sign and its part, one box inside the other (:func:`are_nested`), and no
      frame shows them apart: a DE:244.1 box around a DE:237, or the pictogram of a DE:244.1. Their
      fitted positions may differ (the composite's box gives another distance), their rays do not.
    The sign then takes the class with the highest summed score (``_main_class``).
    """
    keys = [k for k in sorted(fits) if not plate[s.class_code[labels == k]].all()]
    if len(keys) < 2:
        return labels
    members = {k: np.flatnonzero(labels == k) for k in keys}
    code = {k: int(np.bincount(s.class_code[m], weights=scores[m]).argmax()) for k, m in members.items()}
    heading = {k: circular_mean_deg(s.heading_deg[m]) for k, m in members.items()}
    parent = {k: k for k in keys}

    def root(k: int) -> int:
        while parent[k] != k:
            k = parent[k]
        return k

    def shared_frames(a: list[int], b: list[int]) -> tuple[bool, bool]:
        """(seen apart in some frame, seen nested in some frame) for two sets of groups."""
        ia = np.concatenate([members[k] for k in a])
        ib = np.concatenate([members[k] for k in b])
        ii, jj = np.repeat(ia, len(ib)), np.tile(ib, len(ia))
        same = s.file[ii] == s.file[jj]
        if not same.any():
            return False, False
        nested = are_nested(s, ii[same], jj[same], compatible)
        return bool((~nested).any()), bool(nested.any())

    close: set[tuple[int, int]] = set()
    if cfg.same_post_radius_m > 0:
        tree = cKDTree(np.array([fits[k].xy for k in keys]))
        close = {(keys[a], keys[b]) for a, b in tree.query_pairs(cfg.same_post_radius_m)}
    key_set = set(keys)
    nested_groups = {tuple(sorted(map(int, labels[pair]))) for pair in nested_pairs}
    candidates = close | {(i, j) for i, j in nested_groups if i != j and i in key_set and j in key_set}
    for i, j in sorted(candidates):
        ri, rj = root(i), root(j)
        if ri == rj or code[i] == code[j] or angle_diff_deg(heading[i], heading[j]) > cfg.max_facing_diff_deg:
            continue
        group_i, group_j = [k for k in keys if root(k) == ri], [k for k in keys if root(k) == rj]
        apart, together = shared_frames(group_i, group_j)
        if apart or not (together or (i, j) in close):
            continue
        parent[rj] = ri
    lookup = np.arange(int(labels.max()) + 1)
    for k in keys:
        lookup[k] = root(k)
    return lookup[labels]
