"""Where a group's sign stands and how sure that is (fusion step 2).

Each group is a small robust least-squares problem (Cauchy loss): the sign position
plus one GPS offset per *pass* (a tour's sightings with no gap longer than the correlation time),
with the offsets tied to zero by the reported accuracy. Residuals are each ray's perpendicular
miss and each distance estimate's mismatch. Because a pass's sightings share one offset, its GPS
error is never averaged away within the pass; the covariance therefore keeps a GPS floor that does
not shrink with more frames and shrinks as 1/√N over N independent passes. The sign's size class
(VwV-StVO: 0.7×, 1× or 1.25× the catalogue's) is a hypothesis of its own: each is fitted, the most
probable one gives the position and the three fits' mixture the covariance (:func:`fit_sign`).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, least_squares
from scipy.stats import ncx2

from geosigns.config import LocalizeConfig
from geosigns.geometry import RADIUS_68_PER_SIGMA
from geosigns.localize.sightings import Sightings

log = logging.getLogger(__name__)


MIN_SIZE_SHARE = 0.02
"""The least share of a size class in a tour's EM (size_class_shares): no class is ruled out."""
SIZE_CLASS_FACTORS = (420.0 / 600.0, 750.0 / 600.0)
"""A sign's sizes besides the catalogue's: VwV-StVO size classes 1 and 3 of a round sign, on class 2."""


@dataclass(frozen=True)
class SignFit:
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
    classes: tuple[tuple[SignFit, ...], np.ndarray, np.ndarray] | None = None

    def radius_68_m(self, shared_sigma_m: float) -> float:
        """The radius about xy holding 68 % of the position's distribution, with an isotropic error of
        ``shared_sigma_m`` per axis that no sighting or pass measures (only the final fits need it:
        grouping refits a sign many times)."""
        if self.size_mixture is not None:
            weights, offsets_m, sigmas_m = self.size_mixture
            return mixture_radius_m(weights, offsets_m, np.hypot(sigmas_m, shared_sigma_m))
        return RADIUS_68_PER_SIGMA * float(np.sqrt(np.trace(self.cov) / 2.0 + shared_sigma_m**2))


def pass_index(s: Sightings, idx: np.ndarray, cfg: LocalizeConfig) -> np.ndarray:
    """Pass index (0..K-1) of each sighting in ``idx``: per tour, split where time gaps exceed τ."""
    order = np.lexsort((s.time_s[idx], s.tour[idx]))
    tour, t = s.tour[idx][order], s.time_s[idx][order]
    new = np.ones(len(idx), dtype=bool)
    new[1:] = (tour[1:] != tour[:-1]) | (np.diff(t) > cfg.gps_correlation_s)
    passes = np.empty(len(idx), dtype=int)
    passes[order] = np.cumsum(new) - 1
    return passes


def fit_sign(s: Sightings, idx: np.ndarray, cfg: LocalizeConfig) -> SignFit:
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


def with_size_prior(fit: SignFit, prior: np.ndarray, mixture_prior: np.ndarray | None = None) -> SignFit:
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


def size_class_shares(fits: list[SignFit], cfg: LocalizeConfig) -> tuple[np.ndarray, np.ndarray] | None:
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
    s: Sightings, idx: np.ndarray, cfg: LocalizeConfig, size: float
) -> tuple[SignFit, float, float]:
    """The fit of a sign ``size`` × the catalogue's, and its cost under the configured and under the
    measured ray noise (``s.ray_factors``; at the configured-noise fit); unknowns: the position and one
    GPS offset per pass."""
    cam = s.camera_xy[idx]
    ray = s.point_xy[idx] - cam
    dist = size * np.linalg.norm(ray, axis=1)  # a box's distance scales with the sign's real size
    unit = ray / np.linalg.norm(ray, axis=1)[:, None]
    pass_of = pass_index(s, idx, cfg)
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
    sign = SignFit(
        xy=fit.x[:2],
        cov=cov[:2, :2],
        n_passes=n_passes,
        residuals=fit.fun[: 2 * n],
        leverage=np.clip(leverage, 0.0, 1.0),
    )
    return sign, float(fit.cost), float(0.5 * loss(fit.fun**2 / noise_var)[0].sum())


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


def refit(
    s: Sightings, old: np.ndarray, new: np.ndarray, fits: dict[int, SignFit], cfg: LocalizeConfig
) -> dict[int, SignFit]:
    """Fits for the groups of ``new``, reusing those of ``old`` whose members did not change."""
    out = {}
    for k in np.unique(new):
        members = new == k
        before = np.unique(old[members])
        same = len(before) == 1 and np.array_equal(old == before[0], members)
        out[int(k)] = fits[int(before[0])] if same else fit_sign(s, np.flatnonzero(members), cfg)
    return out
