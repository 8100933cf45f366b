"""Ground-truth rider trajectories for simulated tours: synthetic, or smoothed from a real SimRa ride.

A trajectory lives in a local metric frame (``geosigns.geometry.LocalFrame``: east/north metres)
sampled densely (10 Hz); everything the simulator needs — position, compass heading, speed, yaw rate,
forward acceleration — is read from those samples by linear interpolation.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from scipy.interpolate import make_smoothing_spline
from scipy.ndimage import gaussian_filter1d
from scipy.signal import lfilter

from geosigns.errors import TourFormatError
from geosigns.geometry import LocalFrame

SAMPLE_DT_S = 0.1
HOLD_HEADING_BELOW_MPS = 0.5  # at a standstill the bike keeps pointing where it went


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A smooth path sampled every SAMPLE_DT_S seconds; ``time_s`` starts at 0."""

    frame: LocalFrame
    time_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1])

    @cached_property
    def _velocity(self) -> tuple[np.ndarray, np.ndarray]:
        return np.gradient(self.east_m, self.time_s), np.gradient(self.north_m, self.time_s)

    @cached_property
    def speed_samples_mps(self) -> np.ndarray:
        ve, vn = self._velocity
        return np.hypot(ve, vn)

    @cached_property
    def heading_samples_rad(self) -> np.ndarray:
        """Compass heading (0 = north, clockwise), unwrapped, held where the bike stands still."""
        ve, vn = self._velocity
        moving = self.speed_samples_mps >= HOLD_HEADING_BELOW_MPS
        if not moving.any():
            return np.zeros_like(self.time_s)
        raw = np.arctan2(ve, vn)
        idx = np.where(moving, np.arange(len(raw)), 0)
        idx = np.maximum.accumulate(idx)
        first = int(np.argmax(moving))
        idx[:first] = first
        return np.unwrap(raw[idx])

    @cached_property
    def distance_samples_m(self) -> np.ndarray:
        step = np.hypot(np.diff(self.east_m), np.diff(self.north_m))
        return np.concatenate([[0.0], np.cumsum(step)])

    def position(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.interp(t_s, self.time_s, self.east_m), np.interp(t_s, self.time_s, self.north_m)

    def heading_deg(self, t_s: np.ndarray) -> np.ndarray:
        return np.degrees(np.interp(t_s, self.time_s, self.heading_samples_rad)) % 360.0

    def speed_mps(self, t_s: np.ndarray) -> np.ndarray:
        return np.interp(t_s, self.time_s, self.speed_samples_mps)

    def yaw_rate_rad_s(self, t_s: np.ndarray) -> np.ndarray:
        """Clockwise (compass) turn rate."""
        return np.interp(t_s, self.time_s, np.gradient(self.heading_samples_rad, self.time_s))

    def forward_accel_mps2(self, t_s: np.ndarray) -> np.ndarray:
        return np.interp(t_s, self.time_s, np.gradient(self.speed_samples_mps, self.time_s))

    def time_at_distance(self, distance_m: np.ndarray) -> np.ndarray:
        return np.interp(distance_m, self.distance_samples_m, self.time_s)


def gauss_markov(
    rng: np.random.Generator, n: int, dt_s: float, sigma: float, tau_s: float, scale: np.ndarray | None = None
) -> np.ndarray:
    """First-order Gauss–Markov (Ornstein–Uhlenbeck) series with stationary standard deviation
    ``sigma`` (times ``scale``), started in its stationary distribution."""
    phi = np.exp(-dt_s / tau_s)
    w = rng.normal(0.0, 1.0, n) * (np.ones(n) if scale is None else scale)
    drive = sigma * np.sqrt(1.0 - phi**2) * w
    drive[0] = sigma * w[0]
    return np.asarray(lfilter([1.0], [1.0, -phi], drive))


def synthetic_trajectory(
    rng: np.random.Generator,
    duration_s: float,
    frame: LocalFrame,
    cruise_speed_mps: float = 5.0,
    turn_every_m: float = 250.0,
    stop_every_s: float = 90.0,
) -> Trajectory:
    """A smooth urban ride: wandering speed and course, right-angle turns, slow-downs at crossings."""
    n = round(duration_s / SAMPLE_DT_S) + 1
    t = np.arange(n) * SAMPLE_DT_S
    speed = cruise_speed_mps + gauss_markov(rng, n, SAMPLE_DT_S, 0.12 * cruise_speed_mps, 15.0)
    for t_stop in np.arange(rng.uniform(0.4, 1.0) * stop_every_s, duration_s, stop_every_s):
        dip = np.exp(-0.5 * ((t - t_stop) / rng.uniform(2.0, 4.0)) ** 2)
        speed *= 1.0 - rng.uniform(0.6, 1.0) * dip
    speed = np.clip(gaussian_filter1d(speed, 1.0 / SAMPLE_DT_S), 0.0, None)
    distance = np.cumsum(speed) * SAMPLE_DT_S
    turn_rate = gauss_markov(rng, n, SAMPLE_DT_S, np.radians(2.0), 6.0)
    for d_turn in np.arange(rng.uniform(0.5, 1.0) * turn_every_m, distance[-1], turn_every_m):
        i = int(np.searchsorted(distance, d_turn))
        width = round(4.0 / SAMPLE_DT_S)
        turn_rate[i : i + width] += rng.choice([-1.0, 1.0]) * (np.pi / 2) / (width * SAMPLE_DT_S)
    heading = rng.uniform(0.0, 2 * np.pi) + np.cumsum(turn_rate) * SAMPLE_DT_S
    east = np.cumsum(speed * np.sin(heading)) * SAMPLE_DT_S
    north = np.cumsum(speed * np.cos(heading)) * SAMPLE_DT_S
    return Trajectory(frame, t, east, north)


MAX_RIDE_S = 12 * 3600.0


def ride_trajectory(ride_path: Path) -> Trajectory:
    """The smoothed GPS track of a real SimRa ride (smoothing spline, penalty chosen by GCV)."""
    from geosigns.ingest.simra import read_simra

    gps = read_simra(Path(ride_path)).gps.dropna(subset=["lat", "lon"])
    gps = gps[~gps["time_s"].duplicated()].sort_values("time_s")
    if len(gps) < 10:
        raise TourFormatError(f"{ride_path}: only {len(gps)} GPS fixes; a simulated tour needs at least 10")
    lat, lon = gps["lat"].to_numpy(float), gps["lon"].to_numpy(float)
    frame = LocalFrame(float(np.median(lat)), float(np.median(lon)))
    east, north = frame.to_local(lon, lat)
    t_fix = gps["time_s"].to_numpy(float) - float(gps["time_s"].iloc[0])
    if t_fix[-1] > MAX_RIDE_S:  # a clock jump (or days of logging) would be sampled at 10 Hz throughout
        raise TourFormatError(
            f"{ride_path}: its GPS fixes span {t_fix[-1] / 3600:.0f} h; a simulated tour follows one ride of "
            f"at most {MAX_RIDE_S / 3600:.0f} h (a clock jump in the file?)"
        )
    t = np.arange(0.0, t_fix[-1], SAMPLE_DT_S)
    east_s = make_smoothing_spline(t_fix, east)(t)
    north_s = make_smoothing_spline(t_fix, north)(t)
    return Trajectory(frame, t, east_s, north_s)
