"""Fusion of repeated sightings into mapped signs (the paper's future work, Mapillary-style).

1. **Grouping.** Observations are compared pairwise in a local metric plane (azimuthal equidistant,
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
   fitted positions, by their mean pair (:func:`merge_passes`).
2. **Position.** Each group is a small robust least-squares problem (Cauchy loss): the sign position
   plus one GPS offset per *pass* (a tour's sightings with no gap longer than the correlation time),
   with the offsets tied to zero by the reported accuracy. Residuals are each ray's perpendicular
   miss and each distance estimate's mismatch. Because a pass's sightings share one offset, its GPS
   error is never averaged away within the pass; the covariance therefore keeps a GPS floor that does
   not shrink with more frames and shrinks as 1/√N over N independent passes. The sign's size class
   (VwV-StVO: 0.7×, 1× or 1.25× the catalogue's) is a hypothesis of its own: each is fitted, the most
   probable one gives the position and the three fits' mixture the covariance (:func:`fit_sign`).
3. **Attributes.** ``first_seen`` / ``last_seen`` (ISO 8601 UTC) and ``frames`` (the image files that
   show the sign, in time order; ``<tour>/<file>`` when several tours are fused) let a mapper find its
   photos; ``accuracy_m`` is the radius about the position that holds 68 % of its distribution — the
   size classes' mixture (at the tour's own size-class shares, :func:`size_class_shares`), 1.51 σ of the
   covariance where one class is certain, with the ray noise the tour's sightings measured
   (:func:`ray_noise_check`) and, in quadrature, the error every pass shares (``shared_error_m``: what
   neither check can see, which more passes never average away) (× ``accuracy_scale``, calibrated in
   ``benchmarks/localization``);
   ``direction`` is the circular mean of the camera headings + 180° (the sign faces the approaching
   rider); plates (catalogue kind ``plate``) close to a main sign that faces the same way join its
   ``traffic_sign`` value, e.g. ``DE:239,1022-10``.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass

import geopandas as gpd
import numpy as np
import pandas as pd
from pyproj import Transformer
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.optimize import brentq, least_squares
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.stats import chi2, ncx2
from shapely.geometry import Point
from threadpoolctl import threadpool_limits

from geosigns.catalogue import Catalogue, join_codes
from geosigns.config import LocalizeConfig
from geosigns.geometry import RADIUS_68_PER_SIGMA, angle_diff_deg, iso_utc_ms, local_transformer
from geosigns.localize.project import depth_along_axis_m
from geosigns.records import CRS

log = logging.getLogger(__name__)

CHI2_2_CAP = float(-2.0 * np.log(1e-3))  # χ²(2)'s 99.9th percentile: a wrong merge counts no more
CHI2_2_CAPPED_MEAN = 2.0 * (1.0 - 1e-3)  # E[min(χ²(2), CHI2_2_CAP)]
CHECK_ROUNDS = 3
"""Regroupings with the measured accuracy: a phone that under-reports kept some passes of a sign apart."""
MAX_ACCURACY_FACTOR = 3.0
"""A repeat-pass factor beyond this (or below its inverse) is clipped: wrong merges, not a phone."""
MIN_DEPTH_RATIO = 1.25  # a sign's nearest and farthest sightings this far apart in depth tell the pitch
MAX_PITCH_TAN = float(np.tan(np.radians(25.0)))  # a steeper line is a wrong group, not a mount
PITCH_NEIGHBOURS = 7  # signs nearest in time that set the pitch of a sighting
NOT_MAPPED = ("seen_once_low_score", "implausible_height", "lone_plate")
"""An observation's ``not_mapped``: why its sign is not mapped (min_single_view_score, min_sign_height_m /
max_sign_height_m, map_lone_plates); null where it is."""
MAX_RAY_FACTOR = 3.0
MIN_RAY_FACTOR = 0.5
"""Measured ray-noise factors are clipped to [MIN_RAY_FACTOR, MAX_RAY_FACTOR]: a sign's misfit cannot see
the errors its sightings share (a sign a few % off its size class, a heading bias over an approach), so
it may halve the configured noise at most."""
MIN_FREEDOM = 0.1
"""Residuals their fit absorbed more of (1 − leverage below this) say nothing of the noise."""
CHI2_1_MEDIAN = float(chi2.ppf(0.5, 1))  # 0.455
MIN_SIZE_SHARE = 0.02
"""The least share of a size class in a tour's EM (size_class_shares): no class is ruled out."""
SIZE_CLASS_FACTORS = (420.0 / 600.0, 750.0 / 600.0)
"""A sign's sizes besides the catalogue's: VwV-StVO size classes 1 and 3 of a round sign, on class 2."""
SIGN_COLUMNS = (
    "sign_id",
    "traffic_sign",
    "direction",
    "accuracy_m",
    "score",
    "n_observations",
    "n_passes",
    "first_seen",
    "last_seen",
    "frames",
)
_NO_LINK = 1e6  # "distance" of a pair that must not share a sign
NESTED_INSIDE = 0.8
"""A box with this fraction of its area inside another's lies inside it (as ``detect.boxes.PART_INSIDE``)."""


@dataclass(frozen=True)
class _Fit:
    """A group's fitted sign position; the covariance includes each pass's GPS error."""

    xy: np.ndarray
    cov: np.ndarray
    n_passes: int
    size_factor: float = 1.0  # the most probable size class, on the catalogue's
    # the size classes' posterior weights, centres' distances from xy (m) and σ per axis (m); None: one class
    size_mixture: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    # the sightings' normalized residuals (perpendicular misses, then distance mismatches) and their
    # leverages (what the fit's own unknowns absorb of each): what ray_noise_check measures
    residuals: np.ndarray | None = None
    leverage: np.ndarray | None = None
    # every size class's fit and cost (catalogue's, then SIZE_CLASS_FACTORS), under the configured
    # noise and under the noise the tour measured (ray_noise_check); None: one class fitted
    classes: tuple[tuple[_Fit, ...], np.ndarray, np.ndarray] | None = None

    def radius_68_m(self, shared_sigma_m: float) -> float:
        """The radius about xy holding 68 % of the position's distribution, with an isotropic error of
        ``shared_sigma_m`` per axis that no sighting or pass measures (only the final fits need it:
        grouping refits a sign many times)."""
        if self.size_mixture is not None:
            weights, offsets_m, sigmas_m = self.size_mixture
            return mixture_radius_m(weights, offsets_m, np.hypot(sigmas_m, shared_sigma_m))
        return RADIUS_68_PER_SIGMA * float(np.sqrt(np.trace(self.cov) / 2.0 + shared_sigma_m**2))


@dataclass(frozen=True)
class AccuracyCheck:
    """What repeat passes said of the reported GPS accuracy (:func:`repeat_pass_check`)."""

    pairs: int  # pass pairs of one sign with independent GPS errors
    independent_pairs: float  # what they are worth, their correlation along the rides counted
    factor: float  # the real GPS accuracy / the reported one (fuse applies it when > 1)
    applied: bool


@dataclass(frozen=True)
class RayNoiseCheck:
    """What the sightings' own residuals said of the configured ray noise (:func:`ray_noise_check`)."""

    degrees_of_freedom: float  # of the fewer kind of residual: sightings beyond what the fits absorbed
    bearing_factor: float  # the measured perpendicular-miss noise / the configured one
    distance_factor: float  # the measured distance-mismatch noise / the configured one
    applied: bool


@dataclass(frozen=True)
class _Group:
    """One group of sightings after fitting: a main sign or a plate, before plates are attached."""

    label: int
    code: str
    xy: np.ndarray
    accuracy_m: float
    direction_deg: float
    score: float
    n_passes: int
    is_plate: bool
    top_y_px: float  # mean top edge of the boxes: orders the plates on a post
    size_factor: float
    above_camera_m: float  # the sign centre's height above the camera, the tour's pitch out (NaN: unknown)
    above_camera_slack_m: float  # what an unmeasured pitch may add or take (unknown_pitch_deg)


@dataclass(frozen=True)
class _Sightings:
    """Observation arrays in the local plane, in the order of the observations frame."""

    camera_xy: np.ndarray  # (n, 2) metres
    point_xy: np.ndarray  # (n, 2) single-view sign positions
    distance_m: np.ndarray
    heading_deg: np.ndarray
    ray_deg: np.ndarray  # bearing from the camera to the single-view point
    gps_sigma_m: np.ndarray  # per-axis standard deviation
    time_s: np.ndarray
    tour: np.ndarray  # integer codes
    file: np.ndarray  # integer codes (tour-qualified)
    box_xyxy: np.ndarray  # (n, 4)
    class_code: np.ndarray  # integer codes into ``classes``
    classes: tuple[str, ...]
    tour_names: tuple[str, ...]  # what ``tour`` codes ("" without a tour column)
    depth_m: np.ndarray  # along the camera axis
    above_camera_m: np.ndarray  # the box centre's height above a level camera (NaN: unknown)
    # multipliers on the configured perpendicular-miss and distance noise (ray_noise_check)
    ray_factors: tuple[float, float] = (1.0, 1.0)


def circular_mean_deg(angles_deg: np.ndarray) -> float:
    rad = np.radians(angles_deg)
    return float(np.degrees(np.arctan2(np.sin(rad).mean(), np.cos(rad).mean())) % 360.0)


def compatible_classes(catalogue: Catalogue, classes: tuple[str, ...], symmetric: bool = True) -> np.ndarray:
    """Boolean matrix: may sightings of class i and class j be one physical sign?

    Yes if equal or one is a part of the other; with ``symmetric=False`` only if i is j or a part of j
    (a detector sees the bicycle of a DE:240 as DE:237, not a pedestrian in a DE:237).
    """
    known = set(catalogue.codes)
    parts = {c: set(catalogue[c].parts) if c in known else set() for c in classes}
    return np.array(
        [[a == b or a in parts[b] or (symmetric and b in parts[a]) for b in classes] for a in classes],
        dtype=bool,
    )


def _box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    inter = _box_intersection(a, b)
    return inter / (_box_area(a) + _box_area(b) - inter)


def _box_intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    h = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    return w * h


def _box_area(z: np.ndarray) -> np.ndarray:
    return (z[:, 2] - z[:, 0]) * (z[:, 3] - z[:, 1])


def _nested(s: _Sightings, i: np.ndarray, j: np.ndarray, compatible: np.ndarray) -> np.ndarray:
    """Sightings i and j are one sign seen as a composite and its part in one frame: same file, classes
    a part and its sign, one box inside the other (the pictogram inside DE:244.1, or a DE:244.1 box
    around a DE:237 with a rim of background)."""
    inter = _box_intersection(s.box_xyxy[i], s.box_xyxy[j])
    smaller = np.minimum(_box_area(s.box_xyxy[i]), _box_area(s.box_xyxy[j]))
    inside = inter > NESTED_INSIDE * np.where(smaller > 0, smaller, np.inf)
    related = (s.class_code[i] != s.class_code[j]) & compatible[s.class_code[i], s.class_code[j]]
    return (s.file[i] == s.file[j]) & related & inside


def _measurement_var(s: _Sightings, cfg: LocalizeConfig) -> np.ndarray:
    """Per-axis variance of a single-view point from its distance and bearing errors."""
    rel = cfg.distance_sigma_rel**2 + np.radians(cfg.bearing_sigma_deg) ** 2
    return rel * s.distance_m**2 / 2.0


def _gps_difference_var(s: _Sightings, i: np.ndarray, j: np.ndarray, cfg: LocalizeConfig) -> np.ndarray:
    """Per-axis variance of the GPS error difference between sightings i and j of one tour (Gauss–Markov)."""
    rho = np.exp(-np.abs(s.time_s[i] - s.time_s[j]) / cfg.gps_correlation_s)
    return (s.gps_sigma_m[i] ** 2 + s.gps_sigma_m[j] ** 2) * (1.0 - rho)


def _nested_pairs(s: _Sightings, compatible: np.ndarray) -> np.ndarray:
    """(P, 2) indices of the sighting pairs nested in their frame (:func:`_nested`), found frame by frame."""
    order = np.argsort(s.file, kind="stable")
    found = []
    for idx in np.split(order, np.flatnonzero(np.diff(s.file[order])) + 1):
        upper, lower = np.triu_indices(len(idx), k=1)
        ii, jj = idx[upper], idx[lower]
        found.append(np.column_stack([ii, jj])[_nested(s, ii, jj, compatible)])
    return np.concatenate(found) if found else np.zeros((0, 2), dtype=int)


def _pair_distance(
    s: _Sightings, i: np.ndarray, j: np.ndarray, compatible: np.ndarray, cfg: LocalizeConfig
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
            & (_box_iou(s.box_xyxy[i], s.box_xyxy[j]) < 0.5)
            & ~_nested(s, i, j, compatible)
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


def group_sightings(s: _Sightings, compatible: np.ndarray, cfg: LocalizeConfig) -> np.ndarray:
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


def merge_passes(
    s: _Sightings,
    labels: np.ndarray,
    fits: dict[int, _Fit],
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
    first_s = np.array([s.time_s[m].min() for m in members])
    last_s = np.array([s.time_s[m].max() for m in members])
    code = np.array([np.bincount(s.class_code[m]).argmax() for m in members])
    ray = np.array([circular_mean_deg(s.ray_deg[m]) for m in members])

    def distance(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        delta = centre[i] - centre[j]
        d2 = np.einsum("ni,nij,nj->n", delta, np.linalg.inv(cov[i] + cov[j]), delta)
        gap_s = np.maximum(first_s[i], first_s[j]) - np.minimum(last_s[i], last_s[j])
        forbidden = (
            ((tour[i] == tour[j]) & (gap_s <= cfg.gps_correlation_s))
            | ~compatible[code[i], code[j]]
            | (angle_diff_deg(ray[i], ray[j]) > cfg.max_facing_diff_deg)
        )
        return np.where(forbidden, _NO_LINK, np.sqrt(d2))

    max_sigma = float(np.sqrt(2.0 * np.linalg.eigvalsh(cov).max()))
    group = _cluster(centre, cfg.cluster_gate * max_sigma, distance, cfg.cluster_gate, "average")
    lookup = np.zeros(int(labels.max()) + 1, dtype=int)
    lookup[keys] = group
    return lookup[labels]


def absorb_strays(
    s: _Sightings,
    labels: np.ndarray,
    centres: dict[int, np.ndarray],
    part_of: np.ndarray,
    cfg: LocalizeConfig,
) -> np.ndarray:
    """Move the sightings of tiny groups into a bigger group of the same tour that they belong to.

    A stray may join a group of its own class or of a class it is part of (``part_of``).
    Two cues, either suffices: the stray's rays point at the bigger group's sign (ahead of the camera,
    not on the ray's line behind it) at a plausible distance (a box cut too small or too large slides
    the single-view point along its ray), or the stray lies inside the bigger group's track in time (a
    GPS jump or a heading spike in the middle of a sign's sightings moves one or two of them far away).
    """
    sizes = np.bincount(labels)
    targets = np.array([k for k in centres if sizes[k] > cfg.max_stray_size], dtype=int)
    out = labels.copy()
    if len(targets) == 0:
        return out
    centre_xy = np.array([centres[k] for k in targets])
    members = [np.flatnonzero(labels == k) for k in targets]
    t_first = np.array([s.time_s[m].min() for m in members])
    t_last = np.array([s.time_s[m].max() for m in members])
    target_tour = np.array([s.tour[m[0]] for m in members])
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
        in_track = (
            (target_tour == s.tour[idx[0]]) & (t_first < s.time_s[idx].min()) & (s.time_s[idx].max() < t_last)
        )
        for t in np.argsort(score.sum(axis=0)):
            if not (on_ray[t] or in_track[t]):
                continue
            ii, jj = np.repeat(idx, len(members[t])), np.tile(members[t], len(idx))
            if (_pair_distance(s, ii, jj, part_of, cfg) < _NO_LINK).all():
                out[idx] = targets[t]
                break
    return out


def _passes(s: _Sightings, idx: np.ndarray, cfg: LocalizeConfig) -> np.ndarray:
    """Pass index (0..K-1) of each sighting in ``idx``: per tour, split where time gaps exceed τ."""
    order = np.lexsort((s.time_s[idx], s.tour[idx]))
    tour, t = s.tour[idx][order], s.time_s[idx][order]
    new = np.ones(len(idx), dtype=bool)
    new[1:] = (tour[1:] != tour[:-1]) | (np.diff(t) > cfg.gps_correlation_s)
    passes = np.empty(len(idx), dtype=int)
    passes[order] = np.cumsum(new) - 1
    return passes


def fit_sign(s: _Sightings, idx: np.ndarray, cfg: LocalizeConfig) -> _Fit:
    """Robust position of one sign from its sightings ``idx``, its size class unknown.

    Real signs come in size classes (VwV-StVO: a round sign 420, 600 or 750 mm; the catalogue holds
    class 2), and a class-1 sign read as class 2 puts every one of its box distances 43 % too far: one
    error its sightings share, which more frames never average away. The sign is therefore fitted at
    each class (:data:`SIZE_CLASS_FACTORS`, prior ``other_size_share`` split evenly, or the tour's own
    shares, :func:`size_class_shares`); the changing bearings of an approach tell the classes apart where
    their geometry can. The position is the most probable class's, the covariance the classes' mixture
    around it: a sign whose class its sightings cannot tell (seen once or twice from afar) gets the
    radius of that doubt."""
    share = cfg.other_size_share
    if share == 0.0:
        return _fit_at_size(s, idx, cfg, 1.0)[0]
    fits, costs, measured = zip(
        *(_fit_at_size(s, idx, cfg, f) for f in (1.0, *SIZE_CLASS_FACTORS)), strict=True
    )
    classes = (tuple(fits), np.array(costs), np.array(measured))
    return with_size_prior(dataclasses.replace(fits[0], classes=classes), _size_prior(share))


def _size_prior(other_size_share: float) -> np.ndarray:
    """The configured prior of the size classes (catalogue's, then SIZE_CLASS_FACTORS, split evenly)."""
    n = len(SIZE_CLASS_FACTORS)
    return np.array([1.0 - other_size_share] + [other_size_share / n] * n)


def _posterior(prior: np.ndarray, costs: np.ndarray) -> np.ndarray:
    """The size classes' posterior weights (last axis: one sign's classes, or a row per sign)."""
    log_posterior = np.log(prior) - costs  # cost: ½ Σ robust squared residuals, i.e. −log L
    weight = np.exp(log_posterior - log_posterior.max(axis=-1, keepdims=True))
    return weight / weight.sum(axis=-1, keepdims=True)


def with_size_prior(fit: _Fit, prior: np.ndarray, mixture_prior: np.ndarray | None = None) -> _Fit:
    """The sign at its most probable size class under ``prior`` (catalogue's, then SIZE_CLASS_FACTORS),
    with the classes' mixture as covariance; a fit of one class only is returned as it is.

    Both the pick and the mixture weigh the classes by their likelihood under the noise the tour
    measured (:func:`ray_noise_check`; the configured noise where it measured none). The configured σ is
    a prior for phones in general, mostly wider than a tour's; its soft posteriors kept too much weight
    on the other classes and the radii too wide (``benchmarks/tours``' catalogue-size tours at scale
    0.91: 80 % inside ``accuracy_m``, 68 % with the size assumed; docs/localization.md, fusion item 2),
    and a pick under it could not tell a 420 mm sign seen in the two or three frames the filter keeps
    from a 600 mm one: on the tours of size classes 1-3 at 1:3:1 (``benchmarks/tours/size-classes/``) the
    420 mm signs were placed 5.8 m off (median, 3.0× their GPS floor), 3.0 m with the measured noise's
    pick, while the catalogue-size tours' signs moved by 2 % (6 of 259 placed at another size, was 1;
    session 19's scratch run, with the radii of then, had put 9 of 256 there and kept the configured
    pick). The pick's prior is ``prior``, which never ranks the small class below the configured share
    (:func:`size_class_shares`); ``mixture_prior`` (default ``prior``): the shares the mixture's
    posterior starts from."""
    if fit.classes is None:
        return fit
    fits, _, measured = fit.classes
    k = int(np.argmax(_posterior(prior, measured)))  # one class's position: a blend of two fits neither
    weight = _posterior(prior if mixture_prior is None else mixture_prior, measured)
    spread = [f.cov + np.outer(f.xy - fits[k].xy, f.xy - fits[k].xy) for f in fits]
    cov = np.einsum("k,kij->ij", weight, np.array(spread))
    mixture = (
        weight,
        np.array([np.linalg.norm(f.xy - fits[k].xy) for f in fits]),
        np.array([np.sqrt(np.trace(f.cov) / 2.0) for f in fits]),
    )
    factor = (1.0, *SIZE_CLASS_FACTORS)[k]
    return dataclasses.replace(
        fits[k], cov=cov, size_factor=factor, size_mixture=mixture, classes=fit.classes
    )


def size_class_shares(fits: list[_Fit], cfg: LocalizeConfig) -> tuple[np.ndarray, np.ndarray] | None:
    """The tour's prior shares of signs in each size class (catalogue's, then SIZE_CLASS_FACTORS): the
    class pick's and the radius mixture's, or None.

    ``other_size_share`` is a prior for signs in general; a cycle route of 420 mm signs shows more of
    them in the signs whose approach told their class. The maximum-likelihood mixing shares over the
    tour's signs (EM on the classes' likelihoods, from the configured prior; signs that cannot tell
    their class leave the shares where they are). For the pick's prior they come from EM on the
    likelihoods under the configured noise, wider than a tour's (:func:`ray_noise_check`), and raise a
    class's prior where they exceed it, never lower it: those soft likelihoods under-count the small
    class (a scratch run of session 19 on ``benchmarks/localization/size_classes.py``'s routes of classes
    1–3 at 1:3:1: EM found 2–9 % of 420 mm signs, not 20 %, and lowering the prior to it placed more of
    them 43 % too far; session 25: EM under the measured noise, tried for this prior, under-counted
    them too, 420 mm signs 6.1 m off). The pick itself, and the mixture behind the radius, weigh by the
    noise the tour measured (:func:`with_size_prior`); the mixture's shares come from EM on those
    likelihoods, free to fall below the configured prior: a tour of catalogue-size signs then holds no
    size doubt its signs do not show. Measured when the tour holds ``min_size_class_signs`` signs."""
    classes = [f.classes for f in fits if f.classes is not None]
    share = cfg.other_size_share
    if share == 0.0 or cfg.min_size_class_signs == 0 or len(classes) < cfg.min_size_class_signs:
        return None
    configured = _size_prior(share)
    em = _em_shares(np.array([c[1] for c in classes]), configured)
    others = np.maximum(em[1:], configured[1:])
    pick = np.concatenate([[max(MIN_SIZE_SHARE, 1.0 - others.sum())], others])
    pick /= pick.sum()
    mixture = _em_shares(np.array([c[2] for c in classes]), configured)
    log.info(
        "size classes of %d signs: shares %s for the pick, %s for the radius (catalogue's, then %s)",
        len(classes),
        ", ".join(f"{p:.3f}" for p in pick),
        ", ".join(f"{p:.3f}" for p in mixture),
        ", ".join(f"{f:.2f}×" for f in SIZE_CLASS_FACTORS),
    )
    return pick, mixture


def _em_shares(costs: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The mixing shares (at least MIN_SIZE_SHARE each) that maximize the likelihood of the signs'
    class costs (a row per sign), by EM from ``start``."""
    prior = start
    for _ in range(200):
        new = np.maximum(_posterior(prior, costs).mean(axis=0), MIN_SIZE_SHARE)
        new /= new.sum()
        converged = np.abs(new - prior).max() < 1e-5
        prior = new
        if converged:
            break
    return prior


def mixture_radius_m(
    weights: np.ndarray, offsets_m: np.ndarray, sigmas_m: np.ndarray, held: float = 0.68
) -> float:
    """The radius about the chosen position that holds ``held`` of a mixture of isotropic normals
    (component k: weight, distance of its centre, σ per axis).

    The 1.51 σ of the mixture's covariance would overstate it: a far class of small weight adds its
    squared distance to the covariance in full, but only its weight to what a circle holds. Each
    component's share inside radius r is a non-central χ² (2 degrees of freedom) at (r / σ_k)²."""
    sigmas = np.maximum(np.asarray(sigmas_m, dtype=float), 1e-6)
    noncentral = (np.asarray(offsets_m, dtype=float) / sigmas) ** 2

    def excess(r: float) -> float:
        return float(np.dot(weights, ncx2.cdf((r / sigmas) ** 2, 2, noncentral))) - held

    upper = float(np.max(np.asarray(offsets_m) + 5.0 * sigmas))
    return float(brentq(excess, 0.0, upper, xtol=1e-4))


def _fit_at_size(
    s: _Sightings, idx: np.ndarray, cfg: LocalizeConfig, size: float
) -> tuple[_Fit, float, float]:
    """The fit of a sign ``size`` × the catalogue's, and its cost under the configured and under the
    measured ray noise (``s.ray_factors``; at the configured-noise fit); unknowns: the position and one
    GPS offset per pass."""
    cam = s.camera_xy[idx]
    ray = s.point_xy[idx] - cam
    dist = size * np.linalg.norm(ray, axis=1)  # a box's distance scales with the sign's real size
    unit = ray / np.linalg.norm(ray, axis=1)[:, None]
    pass_of = _passes(s, idx, cfg)
    n_passes = int(pass_of.max()) + 1
    gps_var = s.gps_sigma_m[idx] ** 2
    pass_sigma = np.sqrt(np.bincount(pass_of, weights=gps_var) / np.bincount(pass_of))
    pass_time = np.bincount(pass_of, weights=s.time_s[idx]) / np.bincount(pass_of)
    # GPS drift of each sighting away from its pass's common offset
    drift_var = (
        2.0 * gps_var * (1.0 - np.exp(-np.abs(s.time_s[idx] - pass_time[pass_of]) / cfg.gps_correlation_s))
    )
    sigma_perp = np.sqrt((dist * np.radians(cfg.bearing_sigma_deg)) ** 2 + drift_var + 0.01)
    sigma_range = np.sqrt((dist * cfg.distance_sigma_rel) ** 2 + drift_var + 0.01)

    def residuals(x: np.ndarray) -> np.ndarray:
        offsets = x[2:].reshape(n_passes, 2)
        rel = x[:2] - cam + offsets[pass_of]  # sign minus the true camera position
        perp = (unit[:, 0] * rel[:, 1] - unit[:, 1] * rel[:, 0]) / sigma_perp
        along = (np.linalg.norm(rel, axis=1) - dist) / sigma_range
        prior = (offsets / pass_sigma[:, None]).ravel()
        return np.concatenate([perp, along, prior])

    n = len(idx)
    rows = np.arange(n)
    prior_jac = np.zeros((2 * n_passes, 2 + 2 * n_passes))
    prior_jac[:, 2:] = np.diag(np.repeat(1.0 / pass_sigma, 2))

    def jacobian(x: np.ndarray) -> np.ndarray:
        """∂residuals/∂x: a sighting's residuals move with the sign and its own pass's offset alike."""
        offsets = x[2:].reshape(n_passes, 2)
        rel = x[:2] - cam + offsets[pass_of]
        norm = np.maximum(np.linalg.norm(rel, axis=1), 1e-9)
        d_perp = np.column_stack([-unit[:, 1], unit[:, 0]]) / sigma_perp[:, None]
        d_along = rel / (norm * sigma_range)[:, None]
        jac = np.zeros((2 * n, 2 + 2 * n_passes))
        for block, d in ((0, d_perp), (n, d_along)):
            jac[block + rows, 0], jac[block + rows, 1] = d[:, 0], d[:, 1]
            jac[block + rows, 2 + 2 * pass_of], jac[block + rows, 3 + 2 * pass_of] = d[:, 0], d[:, 1]
        return np.vstack([jac, prior_jac])

    x0 = np.concatenate([np.median(cam + unit * dist[:, None], axis=0), np.zeros(2 * n_passes)])
    loss = _cauchy_then_linear(2 * n, cfg.robust_scale)
    fit = least_squares(residuals, x0, jac=jacobian, loss=loss)
    inverse = np.linalg.pinv(fit.jac.T @ fit.jac)
    leverage = np.einsum("ij,jk,ik->i", fit.jac[: 2 * n], inverse, fit.jac[: 2 * n])
    # the fit weighs its sightings by the configured noise; its covariance under the noise the tour
    # measured (ray_noise_check) is the sandwich A⁻¹ Jᵀ D J A⁻¹, D the measured / configured variances
    noise_var = np.concatenate([np.repeat(np.square(s.ray_factors), n), np.ones(2 * n_passes)])
    cov = inverse @ (fit.jac.T * noise_var) @ fit.jac @ inverse
    sign = _Fit(
        xy=fit.x[:2],
        cov=cov[:2, :2],
        n_passes=n_passes,
        residuals=fit.fun[: 2 * n],
        leverage=np.clip(leverage, 0.0, 1.0),
    )
    return sign, float(fit.cost), float(0.5 * loss(fit.fun**2 / noise_var)[0].sum())


def repeat_pass_check(s: _Sightings, labels: np.ndarray, cfg: LocalizeConfig) -> AccuracyCheck:
    """Measure the phone's real GPS accuracy where one sign was passed twice with independent GPS errors.

    A single pass cannot tell its GPS offset from the sign's position, so ``accuracy_m`` rests on the
    reported accuracy, and a phone that under-reports (urban multipath) gets radii too small. Two passes
    of one sign on different tours, or ``repeat_gap_s`` apart, fitted alone, disagree by the difference
    of their GPS errors plus their measurement errors; with honest covariances its Mahalanobis distance²
    is χ²(2). The factor on the GPS part of the covariance that gives them χ²(2)'s mean (each capped at
    its 99.9th percentile, so that a wrong merge counts little) is the measurement: the mean is the most
    efficient estimate of a variance's scale (±11 % on the factor from 20 independent pairs).

    Measurement errors a sign's passes share (a sign smaller than the catalogue's) do not show in the
    difference, so only the GPS part is scaled, and :func:`fuse` only widens: passes that agree better
    than reported may share errors the difference cannot see (a factor below 1 is logged, not applied).
    The differences along two rides are one correlated series (the GPS error difference), so the factor
    counts only once they hold ``min_repeat_pairs`` independent ones (:func:`_independent_pairs`)."""
    diffs, gps_cov, meas_cov, tours, times = [], [], [], [], []
    # the passes see one sign: its size error is not in their difference, nor may it be in its covariance
    shared_size_left_out = dataclasses.replace(cfg, other_size_share=0.0)
    for label in np.unique(labels):
        idx = np.flatnonzero(labels == label)
        pass_of = _passes(s, idx, cfg)
        if pass_of.max() == 0:
            continue
        members = [idx[pass_of == p] for p in range(int(pass_of.max()) + 1)]
        pass_time = [float(s.time_s[m].mean()) for m in members]
        pass_tour = [int(s.tour[m[0]]) for m in members]
        pairs = [
            (p, q)
            for p in range(len(members))
            for q in range(p + 1, len(members))
            if pass_tour[p] != pass_tour[q] or abs(pass_time[p] - pass_time[q]) >= cfg.repeat_gap_s
        ]
        if not pairs:  # e.g. one tour that stopped by a sign: its passes share their GPS error
            continue
        fits = [fit_sign(s, m, shared_size_left_out) for m in members]
        for p, q in pairs:
            # a single pass's fit: its position covariance is the measurements' plus its GPS prior
            gps = np.mean(s.gps_sigma_m[members[p]] ** 2) + np.mean(s.gps_sigma_m[members[q]] ** 2)
            diffs.append(fits[p].xy - fits[q].xy)
            gps_cov.append(gps)
            meas_cov.append(_psd(fits[p].cov + fits[q].cov - gps * np.eye(2)))
            tours.append((pass_tour[p], pass_tour[q]))
            times.append((pass_time[p], pass_time[q]))
    if not diffs:
        return AccuracyCheck(pairs=0, independent_pairs=0.0, factor=1.0, applied=False)
    d, g, m = np.array(diffs), np.array(gps_cov), np.array(meas_cov)
    cov = g[:, None, None] * np.eye(2) + m
    white = np.linalg.solve(np.linalg.cholesky(cov), d[:, :, None])[:, :, 0]
    n_eff = _independent_pairs(np.array(tours), np.array(times), white)
    if cfg.min_repeat_pairs == 0 or n_eff < cfg.min_repeat_pairs:
        log.info(
            "%d repeat-pass pairs, %.1f independent (< min_repeat_pairs %d): accuracy_m from the reported "
            "GPS accuracy",
            len(d),
            n_eff,
            cfg.min_repeat_pairs,
        )
        return AccuracyCheck(pairs=len(d), independent_pairs=round(n_eff, 1), factor=1.0, applied=False)

    def excess(log_k: float) -> float:  # > 0 while the scaled covariances are too small
        scaled = np.exp(2.0 * log_k) * g[:, None, None] * np.eye(2) + m
        dist2 = np.einsum("ni,nij,nj->n", d, np.linalg.inv(scaled), d)
        return float(np.minimum(dist2, CHI2_2_CAP).mean()) - CHI2_2_CAPPED_MEAN

    bound = np.log(MAX_ACCURACY_FACTOR)
    if excess(-bound) <= 0 or excess(bound) >= 0:
        factor = MAX_ACCURACY_FACTOR ** (1 if excess(bound) >= 0 else -1)
        log.warning("repeat passes put the GPS accuracy beyond %.2f× the reported one; clipped", factor)
    else:
        factor = float(np.exp(brentq(excess, -bound, bound, xtol=1e-4)))
    log.info(
        "%d repeat-pass pairs, %.1f independent: GPS accuracy %.2f× the reported one", len(d), n_eff, factor
    )
    return AccuracyCheck(
        pairs=len(d), independent_pairs=round(n_eff, 1), factor=round(factor, 3), applied=True
    )


def ray_noise_check(fits: list[_Fit], cfg: LocalizeConfig) -> RayNoiseCheck:
    """Measure the tour's ray noise (heading and box-size errors) from the misfit of its signs' sightings.

    ``bearing_sigma_deg`` and ``distance_sigma_rel`` are priors for a phone and a detector in general;
    a sign seen in several frames shows what they are on this tour: each sighting's perpendicular miss
    and distance mismatch after the fit, normalized by its configured σ, is N(0, k (1 − h)) with h its
    leverage (what the sign's position and GPS offsets absorbed of it) and k the squared factor on the
    configured σ. The median of r² / (1 − h) over χ²(1)'s median is k, robust to the wrong sightings the
    Cauchy loss set aside. Errors a sign's sightings share (a sign a few % off its size class, a GPS
    offset) do not show in its misfit: they stay with the GPS prior and the size classes. Applied
    when the tour holds ``min_ray_residuals`` degrees of freedom of each kind, clipped to
    [MIN_RAY_FACTOR, MAX_RAY_FACTOR], to the covariances only (:func:`_fit_at_size`): the fits keep
    weighing by the configured noise, whose softer size-class posteriors the measured one would sharpen
    into wrong sizes (a scratch run of session 19, the street-photo tours of ``benchmarks/tours``
    re-fused: 9 of 256 signs at another size class, 1 before)."""
    perp: list[np.ndarray] = []
    along: list[np.ndarray] = []
    for fit in fits:
        if fit.residuals is None or fit.leverage is None:
            continue
        n = len(fit.residuals) // 2
        for out, rows in ((perp, slice(0, n)), (along, slice(n, 2 * n))):
            free = 1.0 - fit.leverage[rows]
            usable = free >= MIN_FREEDOM
            out.append(np.column_stack([fit.residuals[rows][usable] ** 2, free[usable]]))
    if not perp:
        return RayNoiseCheck(degrees_of_freedom=0.0, bearing_factor=1.0, distance_factor=1.0, applied=False)
    factors, dof = [], []
    for part in (np.vstack(perp), np.vstack(along)):
        dof.append(float(part[:, 1].sum()))
        k = float(np.median(part[:, 0] / part[:, 1])) / CHI2_1_MEDIAN if len(part) else 1.0
        factors.append(float(np.clip(np.sqrt(k), MIN_RAY_FACTOR, MAX_RAY_FACTOR)))
    applied = cfg.min_ray_residuals > 0 and min(dof) >= cfg.min_ray_residuals
    log.info(
        "sightings' misfit, %.0f / %.0f degrees of freedom: bearing noise %.2f×, distance noise %.2f× the "
        "configured%s",
        *dof,
        *factors,
        "" if applied else f" (< min_ray_residuals {cfg.min_ray_residuals}: not applied)",
    )
    return RayNoiseCheck(
        degrees_of_freedom=round(min(dof), 1),
        bearing_factor=round(factors[0], 3),
        distance_factor=round(factors[1], 3),
        applied=applied,
    )


@dataclass(frozen=True)
class _PitchSigns:
    """One tour's signs that measured the camera pitch: their times, pitches (tan, up positive), weights."""

    time_s: np.ndarray
    tan_pitch: np.ndarray
    weight: np.ndarray

    @property
    def tour_tan(self) -> float:
        return _weighted_median(self.tan_pitch, self.weight)

    def tan_at(self, time_s: np.ndarray) -> np.ndarray:
        """The pitch at each time: the weighted median of the PITCH_NEIGHBOURS signs nearest in time (a
        phone knocked in its mount mid-ride is followed, one odd sign is outvoted)."""
        k = min(PITCH_NEIGHBOURS, len(self.time_s))
        nearest = np.argsort(np.abs(np.asarray(time_s)[:, None] - self.time_s[None, :]), axis=1)[:, :k]
        return np.array([_weighted_median(self.tan_pitch[n], self.weight[n]) for n in nearest])


def _pitch_deg(signs: _PitchSigns | None) -> float | None:
    return None if signs is None else round(float(np.degrees(np.arctan(signs.tour_tan))), 2)


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    order = np.argsort(values)
    cumulative = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cumulative, cumulative[-1] / 2.0)])


def camera_pitches(s: _Sightings, labels: np.ndarray, cfg: LocalizeConfig) -> dict[int, _PitchSigns | None]:
    """Each tour's signs that measured its camera pitch (None: fewer than ``min_pitch_signs``).

    A sign at height h above the camera seen at depth d shows its centre at tan⁻¹(h / d) − pitch above
    the image centre: as the rider nears, its boxes climb along a line in 1 / d whose intercept is the
    pitch. Each sign seen at depths at least MIN_DEPTH_RATIO apart gives one line, weighed by how well
    its depths pin the intercept; the pitch at a time is the weighted median of the signs near it. A
    sign of another size than the catalogue's scales every depth alike and so only the line's slope:
    its intercept still reads the pitch (so does any static false box seen twice)."""
    slope = s.above_camera_m / s.depth_m  # tan of the angle above the image centre
    found: dict[int, list[tuple[float, float, float]]] = {int(t): [] for t in np.unique(s.tour)}
    known = np.flatnonzero(np.isfinite(slope))
    groups = pd.DataFrame({"label": labels[known], "tour": s.tour[known]}).groupby(["label", "tour"]).indices
    for key, rows in groups.items():
        tour = int(key[1])  # type: ignore[index]  # (label, tour)
        idx = known[rows]
        depth = s.depth_m[idx]
        if len(np.unique(s.file[idx])) < 2 or depth.max() < MIN_DEPTH_RATIO * depth.min():
            continue
        u = 1.0 / depth
        _, intercept = np.polyfit(u, slope[idx], 1)
        if abs(intercept) < MAX_PITCH_TAN:
            weight = len(idx) * float(np.sum((u - u.mean()) ** 2)) / float(np.sum(u**2))
            found[tour].append((float(np.median(s.time_s[idx])), -float(intercept), weight))
    enough = {tour: signs for tour, signs in found.items() if len(signs) >= cfg.min_pitch_signs}
    return {
        tour: _PitchSigns(*(np.array(column) for column in zip(*enough[tour], strict=True)))
        if tour in enough
        else None
        for tour in found
    }


def sign_heights(
    s: _Sightings, idx: np.ndarray, pitches: dict[int, _PitchSigns | None], cfg: LocalizeConfig
) -> tuple[float, float]:
    """(height of the sign's centre above the camera, the slack an unmeasured pitch leaves), medians
    over its sightings; NaN where no sighting knows its height."""
    known = idx[np.isfinite(s.above_camera_m[idx])]
    if len(known) == 0:
        return float("nan"), 0.0
    tan_pitch = np.zeros(len(known))
    slack = s.depth_m[known] * np.tan(np.radians(cfg.unknown_pitch_deg))
    for tour in np.unique(s.tour[known]):
        signs, here = pitches.get(int(tour)), s.tour[known] == tour
        if signs is not None:
            tan_pitch[here] = signs.tan_at(s.time_s[known[here]])
            slack[here] = 0.0
    heights = s.above_camera_m[known] + s.depth_m[known] * tan_pitch
    return float(np.median(heights)), float(np.median(slack))


def _independent_pairs(tours: np.ndarray, times: np.ndarray, white: np.ndarray) -> float:
    """How many independent pass differences the (n, 2) whitened ``white`` hold.

    The differences of one pair of rides, in time order, sample one process, the difference of their
    GPS errors, correlated over its own correlation time. That correlation, ρ(h) = a·exp(−h/τ) at time
    lag h (a < 1: measurement noise), is fitted to the differences' normalized products; each
    difference then counts 1 / Σ_j ρ(h_ij) over its ride pair's differences."""
    _, ride_pair = np.unique(tours, axis=0, return_inverse=True)
    members = [np.flatnonzero(ride_pair == k) for k in range(int(ride_pair.max()) + 1)]
    lags, products = [], []
    for idx in members:
        i, j = np.triu_indices(len(idx), k=1)
        a, b = idx[i], idx[j]
        lags.append(np.abs(times[a] - times[b]).mean(axis=1))
        power = (np.sum(white[a] ** 2, axis=1) + np.sum(white[b] ** 2, axis=1)) / 2.0
        products.append(np.sum(white[a] * white[b], axis=1) / np.maximum(power, 1e-12))
    h, r = np.concatenate(lags), np.concatenate(products)
    if len(h) < 3:
        return float(len(tours))
    best = (np.inf, 0.0, 1.0)
    for tau in np.geomspace(5.0, 5000.0, 61):
        basis = np.exp(-h / tau)
        share = float(np.clip(r @ basis / (basis @ basis), 0.0, 1.0))
        loss = float(np.sum((r - share * basis) ** 2))
        if loss < best[0]:
            best = (loss, share, tau)
    _, share, tau = best
    n_eff = 0.0
    for idx in members:
        lag = np.abs(times[idx][:, None, :] - times[idx][None, :, :]).mean(axis=2)
        rho = share * np.exp(-lag / tau)
        np.fill_diagonal(rho, 1.0)
        n_eff += float(np.sum(1.0 / rho.sum(axis=1)))
    return n_eff


def _clip_factor(factor: float) -> float:
    return float(np.clip(factor, 1.0 / MAX_ACCURACY_FACTOR, MAX_ACCURACY_FACTOR))


def _psd(cov: np.ndarray) -> np.ndarray:
    """The nearest positive semi-definite matrix (negative eigenvalues set to zero)."""
    w, v = np.linalg.eigh(cov)
    return (v * np.clip(w, 0.0, None)) @ v.T


def _refit(
    s: _Sightings, old: np.ndarray, new: np.ndarray, fits: dict[int, _Fit], cfg: LocalizeConfig
) -> dict[int, _Fit]:
    """Fits for the groups of ``new``, reusing those of ``old`` whose members did not change."""
    out = {}
    for k in np.unique(new):
        members = new == k
        before = np.unique(old[members])
        same = len(before) == 1 and np.array_equal(old == before[0], members)
        out[int(k)] = fits[int(before[0])] if same else fit_sign(s, np.flatnonzero(members), cfg)
    return out


def _cauchy_then_linear(n_robust: int, scale: float) -> Callable[[np.ndarray], np.ndarray]:
    """Cauchy loss on the first ``n_robust`` residuals (sightings), plain squares on the GPS priors.

    Robustifying the priors would let one pass's offset escape its reported accuracy.
    """
    c2 = scale**2

    def loss(z: np.ndarray) -> np.ndarray:
        out = np.empty((3, len(z)))
        out[0], out[1], out[2] = z, 1.0, 0.0
        t = 1.0 + z[:n_robust] / c2
        out[0, :n_robust] = c2 * np.log1p(z[:n_robust] / c2)
        out[1, :n_robust] = 1.0 / t
        out[2, :n_robust] = -1.0 / (c2 * t**2)
        return out

    return loss


def _main_class(codes: list[str], scores: np.ndarray, catalogue: Catalogue, nested: np.ndarray) -> str:
    """Score-weighted vote; a sign's parts count half for it (a DE:240 also fires DE:237 boxes).

    Sightings ``nested`` with a sign or part of another class in their frame (:func:`_nested`) do not
    vote while others do: a DE:244.1 box around a DE:237 box is what both a DE:237 (with a rim) and a
    DE:244.1 (with its pictogram) look like, and the parts bonus lifts the composite's score there."""
    if (~nested).any():
        codes = [c for c, n in zip(codes, nested, strict=True) if not n]
        scores = scores[~nested]
    own = pd.Series(scores).groupby(codes).sum()
    support = {
        c: own[c] + 0.5 * sum(own.get(p, 0.0) for p in (catalogue[c].parts if c in catalogue else ()))
        for c in own.index
    }
    return max(support, key=lambda c: (support[c], c))


def _sightings(observations: gpd.GeoDataFrame, transformer: Transformer, cfg: LocalizeConfig) -> _Sightings:
    cam_x, cam_y = transformer.transform(
        observations["camera_lon"].to_numpy(), observations["camera_lat"].to_numpy()
    )
    pt_x, pt_y = transformer.transform(observations.geometry.x.to_numpy(), observations.geometry.y.to_numpy())
    tours = (
        observations["tour"].astype(str)
        if "tour" in observations
        else pd.Series("", index=observations.index)
    )
    accuracy = observations["gps_accuracy_m"].fillna(cfg.default_gps_accuracy_m).to_numpy(dtype=float)
    class_code, classes = pd.factorize(observations["traffic_sign"])
    tour_code, tour_names = pd.factorize(tours)
    bearing_deg = observations["bearing_deg"].to_numpy(dtype=float)
    rel_deg = bearing_deg - observations["camera_heading_deg"].to_numpy(dtype=float)
    above = (
        observations["above_camera_m"].to_numpy(dtype=float)
        if "above_camera_m" in observations
        else np.full(len(observations), np.nan)  # observations written before it was measured
    )
    return _Sightings(
        camera_xy=np.column_stack([cam_x, cam_y]),
        point_xy=np.column_stack([pt_x, pt_y]),
        distance_m=np.hypot(pt_x - cam_x, pt_y - cam_y),
        heading_deg=observations["camera_heading_deg"].to_numpy(dtype=float),
        ray_deg=bearing_deg,
        gps_sigma_m=accuracy / RADIUS_68_PER_SIGMA,
        time_s=observations["time_s"].to_numpy(dtype=float),
        tour=tour_code,
        file=pd.factorize(tours + "/" + observations["file"].astype(str))[0],
        box_xyxy=observations[["x1", "y1", "x2", "y2"]].to_numpy(dtype=float),
        class_code=class_code,
        classes=tuple(classes),
        tour_names=tuple(str(name) for name in tour_names),
        depth_m=depth_along_axis_m(observations["distance_m"].to_numpy(dtype=float), rel_deg, cfg.projection),
        above_camera_m=above,
    )


def fuse(
    observations: gpd.GeoDataFrame, catalogue: Catalogue, cfg: LocalizeConfig
) -> tuple[gpd.GeoDataFrame, gpd.GeoDataFrame]:
    """Group and fuse single-view observations; returns (observations + ``sign_id``, signs).

    ``observations`` is what :func:`geosigns.localize.project.project_detections` returns; a
    ``tour`` column tells tours apart, so observations of several tours concatenated fuse together.
    BLAS runs on one thread here: the fits are thousands of small dense problems, where a second
    thread only waits (scratch, session 23: a sign passed 32 times fitted 3.5x slower on two).
    """
    with threadpool_limits(1, user_api="blas"):
        return _fuse(observations, catalogue, cfg)


def _fuse(
    observations: gpd.GeoDataFrame, catalogue: Catalogue, cfg: LocalizeConfig
) -> tuple[gpd.GeoDataFrame, gpd.GeoDataFrame]:
    obs = observations.reset_index(drop=True).copy()
    if obs.empty:
        obs["sign_id"] = pd.Series(dtype=int)
        obs["not_mapped"] = pd.Series(dtype=object)
        return obs, gpd.GeoDataFrame(columns=[*SIGN_COLUMNS, "geometry"], geometry="geometry", crs=CRS)
    transformer = local_transformer(float(obs["camera_lat"].mean()), float(obs["camera_lon"].mean()))
    reported = _sightings(obs, transformer, cfg)
    compatible = compatible_classes(catalogue, reported.classes)
    part_of = compatible_classes(catalogue, reported.classes, symmetric=False)
    scores = obs["score"].to_numpy(dtype=float)
    plate = np.array([c in catalogue and catalogue[c].kind == "plate" for c in reported.classes], dtype=bool)
    nested_pairs = _nested_pairs(reported, compatible)

    def group_and_fit(s: _Sightings) -> tuple[np.ndarray, dict[int, _Fit]]:
        labels = group_sightings(s, compatible, cfg)
        fits = {k: fit_sign(s, np.flatnonzero(labels == k), cfg) for k in range(int(labels.max()) + 1)}
        for step in (
            lambda lab, f: absorb_strays(s, lab, {k: fit.xy for k, fit in f.items()}, part_of, cfg),
            lambda lab, f: merge_passes(s, lab, f, compatible, cfg),
            lambda lab, f: merge_class_flips(s, lab, f, scores, plate, compatible, nested_pairs, cfg),
        ):
            moved = step(labels, fits)
            fits, labels = _refit(s, labels, moved, fits, cfg), moved
        kept, labels = np.unique(labels, return_inverse=True)
        return labels, {label: fits[int(k)] for label, k in enumerate(kept)}

    def measured(factor: float) -> _Sightings:
        return dataclasses.replace(reported, gps_sigma_m=factor * reported.gps_sigma_m)

    def widened(factor: float, check: AccuracyCheck) -> float:
        """Widen only: passes that agree better than reported may share errors (repeat_pass_check)."""
        return max(1.0, _clip_factor(factor * check.factor)) if check.applied else factor

    labels, fits = group_and_fit(reported)
    noise = ray_noise_check(list(fits.values()), cfg)
    if noise.applied:  # every covariance from here on holds the noise this tour measured (positions stay)
        reported = dataclasses.replace(reported, ray_factors=(noise.bearing_factor, noise.distance_factor))
        fits = {label: fit_sign(reported, np.flatnonzero(labels == label), cfg) for label in fits}
    s, factor = reported, 1.0
    check = repeat_pass_check(s, labels, cfg)
    for _ in range(CHECK_ROUNDS):  # regroup: passes the reported accuracy kept apart may be one sign
        if widened(factor, check) < 1.05 * factor:
            break
        factor = widened(factor, check)
        s = measured(factor)
        labels, fits = group_and_fit(s)
        check = repeat_pass_check(s, labels, cfg)
    if widened(factor, check) != factor:  # the GPS part of every radius, and each pass's weight, as measured
        factor = widened(factor, check)
        s = measured(factor)
        fits = {label: fit_sign(s, np.flatnonzero(labels == label), cfg) for label in fits}
    check = dataclasses.replace(check, factor=round(factor, 3), applied=factor != 1.0)
    shares = size_class_shares(list(fits.values()), cfg)
    if shares is not None:
        fits = {label: with_size_prior(fit, *shares) for label, fit in fits.items()}

    pitches = camera_pitches(s, labels, cfg)
    groups = []
    for label in range(len(fits)):
        idx = np.flatnonzero(labels == label)
        fit = fits[label]
        above_camera_m, above_camera_slack_m = sign_heights(s, idx, pitches, cfg)
        inside = (labels[nested_pairs[:, 0]] == label) & (labels[nested_pairs[:, 1]] == label)
        nested = np.isin(idx, nested_pairs[inside])
        code = _main_class([s.classes[c] for c in s.class_code[idx]], scores[idx], catalogue, nested)
        groups.append(
            _Group(
                label=label,
                code=code,
                xy=fit.xy,
                accuracy_m=cfg.accuracy_scale * fit.radius_68_m(cfg.shared_error_m),
                direction_deg=(circular_mean_deg(s.heading_deg[idx]) + 180.0) % 360.0,
                score=float(scores[idx].mean()),
                n_passes=fit.n_passes,
                is_plate=code in catalogue and catalogue[code].kind == "plate",
                top_y_px=float(s.box_xyxy[idx, 1].mean()),
                size_factor=fit.size_factor,
                above_camera_m=above_camera_m,
                above_camera_slack_m=above_camera_slack_m,
            )
        )
    owner = _attach_plates(groups, cfg)

    several_tours = "tour" in obs and obs["tour"].nunique() > 1
    rows: list[dict[str, object]] = []
    sign_of_group = np.full(len(groups), -1, dtype=int)
    reason_of_group = np.full(len(groups), None, dtype=object)
    n_other_size = 0
    for main in (g for g in groups if owner[g.label] == g.label):
        members = [g for g in groups if owner[g.label] == main.label]
        plates = sorted((g for g in members if g is not main), key=lambda g: g.top_y_px)
        member_labels = [g.label for g in members]
        n_frames = len(np.unique(s.file[np.isin(labels, member_labels)]))
        reason = _not_mapped(main, n_frames, cfg)
        if reason is not None:  # its observations keep sign_id -1 and say why
            reason_of_group[member_labels] = reason
            continue
        sign_of_group[member_labels] = len(rows)
        n_other_size += int(main.size_factor != 1.0)
        seen = obs.loc[np.isin(labels, member_labels)].sort_values("time_s", kind="stable")
        lon, lat = transformer.transform(main.xy[0], main.xy[1], direction="INVERSE")
        rows.append(
            {
                "sign_id": len(rows),
                "traffic_sign": join_codes([main.code, *(p.code for p in plates)]),
                "direction": round(main.direction_deg, 1),
                "accuracy_m": round(main.accuracy_m, 2),
                "score": round(main.score, 4),
                "n_observations": n_frames,
                "n_passes": main.n_passes,
                "first_seen": iso_utc_ms(float(seen["time_s"].iloc[0])),
                "last_seen": iso_utc_ms(float(seen["time_s"].iloc[-1])),
                "frames": _frame_names(seen, several_tours),
                "geometry": Point(lon, lat),
            }
        )
    signs = gpd.GeoDataFrame(rows, columns=[*SIGN_COLUMNS, "geometry"], geometry="geometry", crs=CRS)
    signs.attrs["accuracy_check"] = dataclasses.asdict(check)
    signs.attrs["ray_noise_check"] = dataclasses.asdict(noise)
    signs.attrs["size_class_shares"] = None if shares is None else [round(float(x), 3) for x in shares[0]]
    signs.attrs["size_class_mixture_shares"] = (
        None if shares is None else [round(float(x), 3) for x in shares[1]]
    )
    mains = [g.label for g in groups if owner[g.label] == g.label]
    skipped = pd.Series(reason_of_group[mains], dtype=object).value_counts()
    n_unconfirmed, n_implausible, n_lone_plates = (int(skipped.get(r, 0)) for r in NOT_MAPPED)
    signs.attrs["other_size_class"] = n_other_size
    signs.attrs["implausible_height"] = n_implausible
    signs.attrs["camera_pitch_deg"] = {
        name: _pitch_deg(pitches.get(t)) for t, name in enumerate(s.tour_names)
    }
    obs["sign_id"] = sign_of_group[labels]
    obs["not_mapped"] = reason_of_group[labels]
    log.info(
        "fused %d observations into %d signs (not mapped: %d seen once below min_single_view_score %.2f, "
        "%d at a height no sign hangs, %d plates without a main sign)",
        len(obs),
        len(signs),
        n_unconfirmed,
        cfg.min_single_view_score,
        n_implausible,
        n_lone_plates,
    )
    return obs, signs


def fusion_counts(
    observations: gpd.GeoDataFrame, signs: gpd.GeoDataFrame
) -> dict[str, int | float | list[float] | dict[str, float | None] | None]:
    """What fusion did, for the stage report: signs seen in one frame, signs whose sightings carried
    several classes (class flips and composite/part boxes merged into one sign), observations left
    unmapped (a weak sign seen once, a plate without its main sign), signs placed at another size
    class, and the repeat-pass accuracy check (``signs`` straight from :func:`fuse`, which keeps the
    last two in ``signs.attrs``)."""
    mapped = observations.loc[observations["sign_id"] >= 0]
    classes = mapped.groupby("sign_id")["traffic_sign"].nunique()
    check = signs.attrs.get("accuracy_check", {})
    noise = signs.attrs.get("ray_noise_check", {})
    return {
        "signs_seen_once": int((signs["n_observations"] == 1).sum()) if len(signs) else 0,
        "signs_merged_from_several_classes": int((classes > 1).sum()),
        # seen on two or more passes (tours, or one tour minutes apart) and fused into one (merge_passes)
        "signs_of_several_passes": int((signs["n_passes"] > 1).sum()) if len(signs) else 0,
        "observations_not_mapped": int((observations["sign_id"] < 0).sum()),
        # placed as a sign of another size class than the catalogue's (fit_sign): worth a look on the photos
        "signs_of_another_size_class": int(signs.attrs.get("other_size_class", 0)),
        # not mapped: its boxes put its centre below min_sign_height_m or above max_sign_height_m
        "signs_at_implausible_height": int(signs.attrs.get("implausible_height", 0)),
        # each tour's camera pitch (degrees up) as its signs' boxes measured it (camera_pitches), by tour
        # name; null: too few signs
        "camera_pitch_deg": signs.attrs.get("camera_pitch_deg"),
        "repeat_pass_pairs": int(check.get("pairs", 0)),
        "independent_pairs": float(check.get("independent_pairs", 0.0)),
        "accuracy_factor": float(check.get("factor", 1.0)),
        # the tour's bearing / distance noise as its sightings' misfit measured it (1: not applied)
        "bearing_noise_factor": float(noise.get("bearing_factor", 1.0)) if noise.get("applied") else 1.0,
        "distance_noise_factor": float(noise.get("distance_factor", 1.0)) if noise.get("applied") else 1.0,
        # the tour's own size-class prior (catalogue's, 0.7×, 1.25×; size_class_shares); null: configured
        "size_class_shares": signs.attrs.get("size_class_shares"),
        # ... and the shares behind accuracy_m's size doubt (EM under the measured noise)
        "size_class_mixture_shares": signs.attrs.get("size_class_mixture_shares"),
    }


def merge_class_flips(
    s: _Sightings,
    labels: np.ndarray,
    fits: dict[int, _Fit],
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
    - a frame shows them as a sign and its part, one box inside the other (:func:`_nested`), and no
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
        nested = _nested(s, ii[same], jj[same], compatible)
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


def _not_mapped(main: _Group, n_frames: int, cfg: LocalizeConfig) -> str | None:
    """Why a main sign (with its plates) is not mapped, one of NOT_MAPPED; None: it is."""
    if n_frames == 1 and main.score < cfg.min_single_view_score:
        return NOT_MAPPED[0]  # one frame, a weak box
    low, high = (
        main.above_camera_m - main.above_camera_slack_m,
        main.above_camera_m + main.above_camera_slack_m,
    )
    if high < cfg.min_sign_height_m or low > cfg.max_sign_height_m:  # NaN (unknown height): neither
        return NOT_MAPPED[1]  # below the road or in the sky: a false box its size put far away
    if main.is_plate and not cfg.map_lone_plates:
        return NOT_MAPPED[2]  # a plate says nothing without its sign (and is mostly a false box)
    return None


def _attach_plates(groups: list[_Group], cfg: LocalizeConfig) -> list[int]:
    """For each group, the label of the group whose sign it is part of: a plate's nearest main sign."""
    owner = [g.label for g in groups]
    mains = [g for g in groups if not g.is_plate]
    for plate in (g for g in groups if g.is_plate):
        near = [
            (float(np.hypot(*(m.xy - plate.xy))), m.label)
            for m in mains
            if np.hypot(*(m.xy - plate.xy)) <= cfg.plate_merge_radius_m
            and angle_diff_deg(m.direction_deg, plate.direction_deg) <= cfg.max_facing_diff_deg
        ]
        if near:
            owner[plate.label] = min(near)[1]
    return owner


def _frame_names(seen: pd.DataFrame, several_tours: bool) -> list[str]:
    """The distinct image files of a sign's sightings in time order (``<tour>/<file>`` across tours)."""
    names = seen["file"].astype(str)
    if several_tours:
        names = seen["tour"].astype(str) + "/" + names
    return list(dict.fromkeys(names))
