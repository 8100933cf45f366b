"""What a tour's own sightings say of the noise it was fused under (fusion steps 4 and 5).

:func:`repeat_pass_check` measures the phone's real GPS accuracy where a sign was passed twice with
independent GPS errors; :func:`ray_noise_check` measures the bearing and distance noise from the
signs' misfit. Both return a factor on the configured or reported figure and whether it applies;
:func:`geosigns.localize.fuse.fuse` applies them (docs/localization.md, fusion items 4 and 5).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq
from scipy.stats import chi2

from geosigns.config import LocalizeConfig
from geosigns.localize.fit import SignFit, fit_sign, pass_index
from geosigns.localize.sightings import Sightings

log = logging.getLogger(__name__)


CHI2_2_CAP = float(-2.0 * np.log(1e-3))  # χ²(2)'s 99.9th percentile: a wrong merge counts no more
CHI2_2_CAPPED_MEAN = 2.0 * (1.0 - 1e-3)  # E[min(χ²(2), CHI2_2_CAP)]
MAX_ACCURACY_FACTOR = 3.0
"""A repeat-pass factor beyond this (or below its inverse) is clipped: wrong merges, not a phone."""
MAX_RAY_FACTOR = 3.0
MIN_RAY_FACTOR = 0.5
"""Measured ray-noise factors are clipped to [MIN_RAY_FACTOR, MAX_RAY_FACTOR]: a sign's misfit cannot see
the errors its sightings share (a sign a few % off its size class, a heading bias over an approach), so
it may halve the configured noise at most."""
MIN_FREEDOM = 0.1
"""Residuals their fit absorbed more of (1 − leverage below this) say nothing of the noise."""
CHI2_1_MEDIAN = float(chi2.ppf(0.5, 1))  # 0.455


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


def repeat_pass_check(s: Sightings, labels: np.ndarray, cfg: LocalizeConfig) -> AccuracyCheck:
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
        pass_of = pass_index(s, idx, cfg)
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


def clip_accuracy_factor(factor: float) -> float:
    return float(np.clip(factor, 1.0 / MAX_ACCURACY_FACTOR, MAX_ACCURACY_FACTOR))


def _psd(cov: np.ndarray) -> np.ndarray:
    """The nearest positive semi-definite matrix (negative eigenvalues set to zero)."""
    w, v = np.linalg.eigh(cov)
    return (v * np.clip(w, 0.0, None)) @ v.T


def ray_noise_check(fits: list[SignFit], cfg: LocalizeConfig) -> RayNoiseCheck:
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
