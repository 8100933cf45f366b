"""Geometry and time helpers the stages share: one definition each.

* the local metric plane: :class:`LocalFrame` (azimuthal equidistant on WGS84 around an origin, exact
  enough over a few km; for positions: the simulator's world, fusing sightings) and :func:`local_xy_m`
  (equirectangular on a sphere; cheap, for the short steps between consecutive fixes: velocities,
  de-duplication distances);
* the pinhole's focal length ↔ horizontal angle of view;
* the difference and the mean of compass angles;
* radii of a circular 2-D Gaussian position error (what a GPS accuracy figure means);
* epoch seconds as ISO 8601 UTC text.

pyproj and pandas are imported where they are needed, so that importing this module stays cheap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import pandas as pd
    from pyproj import Transformer

WGS84 = "EPSG:4326"
EARTH_RADIUS_M = 6_371_008.8  # mean radius (IUGG), for the equirectangular plane


# --- the local metric plane ----------------------------------------------------------------------


@dataclass(frozen=True)
class LocalFrame:
    """East/north metres around (origin_lat, origin_lon): azimuthal equidistant on WGS84.

    Scale and azimuth errors stay below 1e-4 within 10 km of the origin.
    """

    origin_lat: float
    origin_lon: float

    @cached_property
    def transformer(self) -> Transformer:
        """WGS84 lon/lat → east/north metres (``direction="INVERSE"`` goes back)."""
        from pyproj import Transformer

        proj = f"+proj=aeqd +lat_0={self.origin_lat} +lon_0={self.origin_lon} +datum=WGS84 +units=m"
        return Transformer.from_crs(WGS84, proj, always_xy=True)

    def to_lonlat(self, east_m: ArrayLike, north_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        lon, lat = self.transformer.transform(east_m, north_m, direction="INVERSE")
        return np.asarray(lon), np.asarray(lat)

    def to_local(self, lon: ArrayLike, lat: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        east, north = self.transformer.transform(lon, lat)
        return np.asarray(east), np.asarray(north)


def local_transformer(lat_deg: float, lon_deg: float) -> Transformer:
    """WGS84 lon/lat → the :class:`LocalFrame` plane centred on (lat_deg, lon_deg)."""
    return LocalFrame(lat_deg, lon_deg).transformer


def local_xy_m(lat: ArrayLike, lon: ArrayLike, lat0: float, lon0: float) -> tuple[np.ndarray, np.ndarray]:
    """East and north metres from (lat0, lon0), equirectangular on a sphere of EARTH_RADIUS_M.

    Cheaper than :class:`LocalFrame` and 0.1–0.3 % off in scale at mid latitudes (a sphere, not the
    ellipsoid): far below GPS noise for the speeds and de-duplication distances it serves. (Changing
    it would move ingest speeds, and so filter decisions at their thresholds, by that much.)
    """
    x = np.radians(np.asarray(lon) - lon0) * EARTH_RADIUS_M * np.cos(np.radians(lat0))
    y = np.radians(np.asarray(lat) - lat0) * EARTH_RADIUS_M
    return x, y


# --- pinhole camera ------------------------------------------------------------------------------


def focal_length_px(hfov_deg: float, width_px: float) -> float:
    """Focal length in pixels of a rectilinear camera: f = w / (2·tan(hfov/2))."""
    return float(width_px / (2.0 * np.tan(np.radians(hfov_deg) / 2.0)))


def angle_of_view_deg(focal_length: float, width: float) -> float:
    """Angle of view 2·atan(w / (2·f)) of a rectilinear lens; f and w in one unit (mm, px)."""
    return math.degrees(2 * math.atan(width / (2 * focal_length)))


# --- angles --------------------------------------------------------------------------------------


def angle_diff_deg(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Absolute difference of two compass angles, 0–180° (NaN where either is NaN)."""
    return np.abs((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0)


def circular_mean_deg(angles_deg: ArrayLike) -> float:
    """The mean direction of compass angles, 0–360° (359° and 1° average to 0°, not 180°)."""
    rad = np.radians(np.asarray(angles_deg, dtype=float))
    return float(np.degrees(np.arctan2(np.sin(rad).mean(), np.cos(rad).mean())) % 360.0)


# --- GPS error radii -----------------------------------------------------------------------------


def radius_per_sigma(fraction: float) -> float:
    """The radius holding ``fraction`` of a circular 2-D Gaussian error, in per-axis σ (Rayleigh)."""
    return math.sqrt(-2.0 * math.log(1.0 - fraction))


RADIUS_68_PER_SIGMA = radius_per_sigma(0.68)  # 1.51: Android's accuracy, geosigns' gps_accuracy_m
ACCURACY_KINDS: dict[str, float] = {
    "radius68": 1.0,  # the radius holding 68 %: Android Location.getAccuracy(), SimRa
    "sigma": RADIUS_68_PER_SIGMA,  # 1 σ per axis: many simulators, some receivers
    "cep": RADIUS_68_PER_SIGMA / radius_per_sigma(0.5),  # circular error probable (50 %): 1.28
    "drms": RADIUS_68_PER_SIGMA / math.sqrt(2.0),  # root-mean-square radius: 1.07
    "radius95": RADIUS_68_PER_SIGMA / radius_per_sigma(0.95),  # 95 % radius: 0.62
}
"""What a source's accuracy figure may state, as the factor that makes it the 68 % radius."""


# --- time ----------------------------------------------------------------------------------------


Timespec = Literal["auto", "hours", "minutes", "seconds", "milliseconds", "microseconds", "nanoseconds"]


def nearest_gap_s(sorted_s: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """Seconds from each of ``times_s`` to the nearest of ``sorted_s`` (ascending, not empty)."""
    at = np.searchsorted(sorted_s, times_s)  # sorted_s[at - 1] < t <= sorted_s[at]
    last = len(sorted_s) - 1
    below, above = sorted_s[np.clip(at - 1, 0, last)], sorted_s[np.clip(at, 0, last)]
    return np.minimum(np.abs(times_s - below), np.abs(times_s - above))


def iso_utc(time_s: float, timespec: Timespec = "seconds") -> str:
    """Epoch seconds → ISO 8601 UTC with offset, ``2026-06-01T10:00:00+00:00`` (pandas' timespec); a
    time beyond what a timestamp holds (years 1677–2262) as ``epoch 1e+300 s``, for the messages that
    report such a clock."""
    import pandas as pd

    try:
        return pd.Timestamp(time_s, unit="s", tz="UTC").isoformat(timespec=timespec)
    except (OverflowError, ValueError, pd.errors.OutOfBoundsDatetime):
        return f"epoch {time_s:.6g} s"


def iso_utc_ms(time_s: float) -> str:
    """Epoch seconds → ISO 8601 UTC with milliseconds and ``Z``, ``2026-06-01T10:00:00.000Z``."""
    import pandas as pd

    return pd.Timestamp(time_s, unit="s", tz="UTC").strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def iso_utc_ms_series(time_s: pd.Series) -> pd.Series:
    """:func:`iso_utc_ms` for a whole column (index kept)."""
    import pandas as pd

    stamps = pd.to_datetime(time_s.astype(float), unit="s", utc=True)
    return stamps.dt.strftime("%Y-%m-%dT%H:%M:%S.%f").str[:-3] + "Z"
