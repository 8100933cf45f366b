"""Fusion of repeated sightings into mapped signs (the paper's future work, Mapillary-style).

:func:`fuse` runs the steps on a tour's (or several tours') observations: arrays in a local plane
(``sightings.py``) → groups of sightings that are one sign, joined across strays, passes and class
flips (``group.py``) → one robust fit per sign at each size class it may have (``fit.py``) → the
ray noise and the GPS accuracy as the tour's sightings measured them, then regrouped and refitted
(``checks.py``) → the camera pitch and each sign's height (``height.py``) → plates joined to their
main sign, the signs not mapped set aside, the signs table. docs/localization.md says why each step
is as it is.

**Attributes.** ``first_seen`` / ``last_seen`` (ISO 8601 UTC) and ``frames`` (the image files that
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
from dataclasses import dataclass

import geopandas as gpd
import numpy as np
import pandas as pd
from shapely.geometry import Point
from threadpoolctl import threadpool_limits

from geosigns.catalogue import Catalogue, join_codes
from geosigns.config import LocalizeConfig
from geosigns.geometry import (
    angle_diff_deg,
    circular_mean_deg,
    iso_utc_ms,
    local_transformer,
)
from geosigns.localize.checks import AccuracyCheck, clip_accuracy_factor, ray_noise_check, repeat_pass_check
from geosigns.localize.fit import SignFit, fit_sign, refit, size_class_shares, with_size_prior
from geosigns.localize.group import absorb_strays, group_sightings, merge_class_flips, merge_passes
from geosigns.localize.height import camera_pitches, pitch_deg, sign_heights
from geosigns.localize.sightings import (
    Sightings,
    compatible_classes,
    find_nested_pairs,
    to_sightings,
)
from geosigns.records import CRS

log = logging.getLogger(__name__)


CHECK_ROUNDS = 3
"""Regroupings with the measured accuracy: a phone that under-reports kept some passes of a sign apart."""
NOT_MAPPED = ("seen_once_low_score", "implausible_height", "lone_plate")
"""An observation's ``not_mapped``: why its sign is not mapped (min_single_view_score, min_sign_height_m /
max_sign_height_m, map_lone_plates); null where it is."""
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


def fuse(
    observations: gpd.GeoDataFrame,
    catalogue: Catalogue,
    cfg: LocalizeConfig,
    tours_named: bool | None = None,
) -> tuple[gpd.GeoDataFrame, gpd.GeoDataFrame]:
    """Group and fuse single-view observations; returns (observations + ``sign_id``, signs).

    ``observations`` is what :func:`geosigns.localize.project.project_detections` returns; a
    ``tour`` column tells tours apart, so observations of several tours concatenated fuse together.
    ``tours_named``: whether a sign's ``frames`` are ``<tour>/<file>`` (default: where the observations
    hold several tours; a fusion of several tours says True, even when only one of them saw signs).
    BLAS runs on one thread here: the fits are thousands of small dense problems, where a second
    thread only waits (scratch, session 23: a sign passed 32 times fitted 3.5x slower on two).
    """
    with threadpool_limits(1, user_api="blas"):
        return _fuse(observations, catalogue, cfg, tours_named)


def _fuse(
    observations: gpd.GeoDataFrame, catalogue: Catalogue, cfg: LocalizeConfig, tours_named: bool | None
) -> tuple[gpd.GeoDataFrame, gpd.GeoDataFrame]:
    obs = observations.reset_index(drop=True).copy()
    if obs.empty:
        obs["sign_id"] = pd.Series(dtype=int)
        obs["not_mapped"] = pd.Series(dtype=object)
        return obs, gpd.GeoDataFrame(columns=[*SIGN_COLUMNS, "geometry"], geometry="geometry", crs=CRS)
    transformer = local_transformer(float(obs["camera_lat"].mean()), float(obs["camera_lon"].mean()))
    reported = to_sightings(obs, transformer, cfg)
    compatible = compatible_classes(catalogue, reported.classes)
    part_of = compatible_classes(catalogue, reported.classes, symmetric=False)
    scores = obs["score"].to_numpy(dtype=float)
    plate = np.array([c in catalogue and catalogue[c].kind == "plate" for c in reported.classes], dtype=bool)
    nested_pairs = find_nested_pairs(reported, compatible)

    def group_and_fit(s: Sightings) -> tuple[np.ndarray, dict[int, SignFit]]:
        labels = group_sightings(s, compatible, cfg)
        fits = {k: fit_sign(s, np.flatnonzero(labels == k), cfg) for k in range(int(labels.max()) + 1)}
        for step in (
            lambda lab, f: absorb_strays(s, lab, {k: fit.xy for k, fit in f.items()}, part_of, cfg),
            lambda lab, f: merge_passes(s, lab, f, compatible, cfg),
            lambda lab, f: merge_class_flips(s, lab, f, scores, plate, compatible, nested_pairs, cfg),
        ):
            moved = step(labels, fits)
            fits, labels = refit(s, labels, moved, fits, cfg), moved
        kept, labels = np.unique(labels, return_inverse=True)
        return labels, {label: fits[int(k)] for label, k in enumerate(kept)}

    def measured(factor: float) -> Sightings:
        return dataclasses.replace(reported, gps_sigma_m=factor * reported.gps_sigma_m)

    def widened(factor: float, check: AccuracyCheck) -> float:
        """Widen only: passes that agree better than reported may share errors (repeat_pass_check)."""
        return max(1.0, clip_accuracy_factor(factor * check.factor)) if check.applied else factor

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
        # at the catalogue's size; a sign of another size class is nearer or farther, its height alike
        above_camera_m, above_camera_slack_m = (
            v * fit.size_factor for v in (above_camera_m, above_camera_slack_m)
        )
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

    several_tours = "tour" in obs and (obs["tour"].nunique() > 1 if tours_named is None else tours_named)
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
                "direction": round(main.direction_deg, 1) % 360.0,  # 359.97 rounds to 0.0, not 360.0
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
    signs.attrs["camera_pitch_deg"] = {name: pitch_deg(pitches.get(t)) for t, name in enumerate(s.tour_names)}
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


def _main_class(codes: list[str], scores: np.ndarray, catalogue: Catalogue, nested: np.ndarray) -> str:
    """Score-weighted vote; a sign's parts count half for it (a DE:240 also fires DE:237 boxes).

    Sightings ``nested`` with a sign or part of another class in their frame (:func:`are_nested`) do not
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
