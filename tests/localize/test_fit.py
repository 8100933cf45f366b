"""A sign's fit and its radius (geosigns/localize/fit.py); the fits through fuse: test_fuse.py."""

from __future__ import annotations

import numpy as np
import pytest

from geosigns.geometry import RADIUS_68_PER_SIGMA
from geosigns.localize.fit import mixture_radius_m


def test_the_radius_of_a_mixture_holds_68_percent_of_it() -> None:
    # one class: the 1.51 sigma of a 2-D normal
    assert mixture_radius_m(np.array([1.0]), np.array([0.0]), np.array([2.0])) == pytest.approx(
        RADIUS_68_PER_SIGMA * 2.0, abs=1e-3
    )
    # a likely class and a far, unlikely one: counted by what a circle holds, not by the squared distance
    weights, offsets, sigmas = np.array([0.85, 0.15]), np.array([0.0, 9.0]), np.array([2.0, 3.0])
    radius = mixture_radius_m(weights, offsets, sigmas)
    rng = np.random.default_rng(0)
    k = rng.choice(2, size=200_000, p=weights)
    xy = rng.normal(size=(len(k), 2)) * sigmas[k, None] + np.column_stack([offsets[k], np.zeros(len(k))])
    assert np.mean(np.hypot(*xy.T) <= radius) == pytest.approx(0.68, abs=0.005)
    covariance_radius = RADIUS_68_PER_SIGMA * np.sqrt(np.dot(weights, sigmas**2 + offsets**2 / 2))
    assert radius < 0.8 * covariance_radius
