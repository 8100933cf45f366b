"""The camera's pitch and each sign's height above it (fusion step 8: what is not mapped).

A false box below the horizon is small, so its size puts it far away, and there metres under the
road; a phone is rarely level, so each tour's pitch is measured from the climb of its signs' boxes
first (:func:`camera_pitches`), then each sign's height with it taken out (:func:`sign_heights`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from geosigns.config import LocalizeConfig
from geosigns.localize.sightings import Sightings

MIN_DEPTH_RATIO = 1.25  # a sign's nearest and farthest sightings this far apart in depth tell the pitch
MAX_PITCH_TAN = float(np.tan(np.radians(25.0)))  # a steeper line is a wrong group, not a mount
PITCH_NEIGHBOURS = 7  # signs nearest in time that set the pitch of a sighting


@dataclass(frozen=True)
class PitchSigns:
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


def pitch_deg(signs: PitchSigns | None) -> float | None:
    return None if signs is None else round(float(np.degrees(np.arctan(signs.tour_tan))), 2)


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    order = np.argsort(values)
    cumulative = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cumulative, cumulative[-1] / 2.0)])


def camera_pitches(s: Sightings, labels: np.ndarray, cfg: LocalizeConfig) -> dict[int, PitchSigns | None]:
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
        tour: PitchSigns(*(np.array(column) for column in zip(*enough[tour], strict=True)))
        if tour in enough
        else None
        for tour in found
    }


def sign_heights(
    s: Sightings, idx: np.ndarray, pitches: dict[int, PitchSigns | None], cfg: LocalizeConfig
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
