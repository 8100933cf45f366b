"""GPS and sensor series: cleaning (reported, never silent), speed from positions, per-frame interpolation.

Positions are handled in a local east/north plane around the track's first fix (equirectangular); over a
tour's extent (tens of km) its distortion is far below GPS noise. Linear interpolation between fixes is
fine at GPS rates (1–3 s), where a bicycle moves a few metres.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d

from geosigns.errors import TourFormatError
from geosigns.geometry import EARTH_RADIUS_M, local_xy_m
from geosigns.ingest.heading import heading_series, interp_circular_deg

VELOCITY_SMOOTH_S = 3.0  # σ of the Gaussian over the velocity from which speed and course come
SPIKE_MIN_M = 6.0
"""A fix this far off the line between its neighbours may be a spike (GPS error moves < 1 m per second)."""
SPIKE_SHARE = 0.25
SPIKE_TURN_DEG = 100.0
SPIKE_MAX_SPAN_S = 10.0
"""Neighbours further apart in time than this say nothing about the fix between them."""
JUMP_MIN_M = 6.0
"""A step between two fixes this far from the motion the phone reported (or its neighbours made) is a jump."""
BURST_MAX_S = 30.0
"""A jump and the jump back this far apart at most are one burst; longer offsets are the GPS's slow error."""
BURST_RETURN_SHARE = 0.5
"""The jump back cancels the jump out to within this share of it: the same offset, undone."""
BURST_END_MAX_S = 10.0
"""A jump with no return this close to the track's start or end cuts off fixes that sat off (a receiver
settling, a burst the ride's end cut short), where the phone's Doppler says it was a jump."""
DOPPLER_MAX_JUMP_SHARE = 0.1
"""Speeds and bearings that miss more of the steps than this are not a phone's Doppler: not used."""
MAX_TIME_GAP_S = 12 * 3600.0
"""A part of a series this far in time from the rest may be strays, not of the recording."""
STRAY_MAX_ROWS = 10
STRAY_MAX_SHARE = 0.01
"""... if it holds at most this many rows, or this share of the largest part's."""
MAX_SPAN_S = 31 * 86400.0
"""A series spanning longer is no one recording (a mis-set clock on part of it): fatal."""
MAX_SENSOR_VALUE = 1e6
"""No phone sensor reads this much in its unit (m/s², rad/s, µT): a corrupt row, not a reading."""
GPS_COLUMNS = ("time_s", "lat", "lon", "altitude_m", "speed_mps", "bearing_deg", "accuracy_m")
SENSOR_COLUMNS = ("time_s", "x", "y", "z")


def clean_gps(gps: pd.DataFrame, source: str) -> tuple[pd.DataFrame, list[str]]:
    """Drop unusable fixes, sort, drop repeated times; every repair becomes a problem line.

    ``gps`` has float columns time_s, lat, lon and any of the optional GPS_COLUMNS (NaN = unknown).
    Raises TourFormatError when no usable fix is left.
    """
    problems: list[str] = []
    gps = gps.reindex(columns=list(GPS_COLUMNS))
    n_rows = len(gps)
    bad_time = gps["time_s"].isna()
    if bad_time.any():
        problems.append(f"{source}: dropped {int(bad_time.sum())} GPS rows without a readable time")
    bad_pos = ~bad_time & ~(gps["lat"].between(-90, 90) & gps["lon"].between(-180, 180))
    if bad_pos.any():
        problems.append(
            f"{source}: dropped {int(bad_pos.sum())} GPS rows with missing, non-numeric or "
            "out-of-range lat/lon"
        )
    gps = gps[~bad_time & ~bad_pos]
    if gps.empty:
        raise TourFormatError(
            f"{source}: none of its {n_rows} GPS rows has a readable time and a valid lat/lon; "
            "see docs/tour-format.md"
        )
    accuracy = gps["accuracy_m"]
    no_accuracy = accuracy.notna() & ~(np.isfinite(accuracy) & (accuracy > 0))  # 0, negative, inf: unknown
    if no_accuracy.any():
        gps = gps.assign(accuracy_m=gps["accuracy_m"].mask(no_accuracy))
        problems.append(
            f"{source}: {int(no_accuracy.sum())} GPS fixes report an accuracy of 0, below 0 or infinite "
            "(loggers write 0 for unknown): read as unknown ([localize] default_gps_accuracy_m)"
        )
    for column, unknown_when in (
        ("speed_mps", ~(np.isfinite(gps["speed_mps"]) & (gps["speed_mps"] >= 0))),  # -1: unknown to some
        ("bearing_deg", ~np.isfinite(gps["bearing_deg"])),
    ):
        unknown = gps[column].notna() & unknown_when
        if unknown.any():
            gps = gps.assign(**{column: gps[column].mask(unknown)})
            problems.append(
                f"{source}: {int(unknown.sum())} GPS fixes with {column} below 0 or infinite: unknown"
            )
    gps, more = _timeline(gps, source, "GPS")
    problems += more
    # spikes first (a spike beside a burst would hide its jump), then bursts, then spikes again: a fix
    # the shift left off on its own
    spikes = gps_spikes(gps)
    gps = gps[~spikes].reset_index(drop=True)
    offsets_m, n_bursts = gps_bursts(gps)
    if n_bursts:
        gps = _shifted(gps, -offsets_m)
    after = gps_spikes(gps)
    gps = gps[~after].reset_index(drop=True)
    if spikes.any() or after.any():
        problems.append(
            f"{source}: dropped {int(spikes.sum() + after.sum())} GPS fixes that jump away and straight back "
            f"(more than {SPIKE_MIN_M:.0f} m off the line of their neighbours; multipath)"
        )
    if n_bursts:
        moved = np.hypot(offsets_m[:, 0], offsets_m[:, 1]) > 0
        problems.append(
            f"{source}: shifted {int(moved.sum())} GPS fixes of {n_bursts} bursts back onto the track (they "
            f"jumped more than {JUMP_MIN_M:.0f} m off the reported motion and back within "
            f"{BURST_MAX_S:.0f} s, or off the track's first or last {BURST_END_MAX_S:.0f} s; multipath)"
        )
    return _with_motion(gps), problems


def gps_spikes(gps: pd.DataFrame) -> np.ndarray:
    """Fixes that leave the track and come straight back: off the line between their neighbours by more
    than SPIKE_MIN_M (or SPIKE_SHARE of the neighbours' distance, for turns at sparse fixes), with a
    turn of more than SPIKE_TURN_DEG between the legs in and out, each more than SPIKE_MIN_M off the
    phone's reported motion (without one: longer than SPIKE_MIN_M), so that a burst's edge, whose one leg
    runs along the track, is left to :func:`gps_bursts`. A real turn bends the track by ~90° at
    most at riding speed; a jump and its return reverse it. One fix is dropped at a time, the worst first,
    so a burst's neighbours are judged against good fixes."""
    t = gps["time_s"].to_numpy(dtype=float)
    x, y = local_xy_m(gps["lat"].to_numpy(), gps["lon"].to_numpy(), gps["lat"].iat[0], gps["lon"].iat[0])
    doppler = _doppler_mps(gps)
    spike = np.zeros(len(t), dtype=bool)
    while True:
        idx = np.flatnonzero(~spike)
        if len(idx) < 3:
            return spike
        a, b, c = idx[:-2], idx[1:-1], idx[2:]
        w = (t[b] - t[a]) / np.maximum(t[c] - t[a], 1e-9)
        off = np.hypot(x[b] - (x[a] + w * (x[c] - x[a])), y[b] - (y[a] + w * (y[c] - y[a])))
        limit = np.maximum(SPIKE_MIN_M, SPIKE_SHARE * np.hypot(x[c] - x[a], y[c] - y[a]))
        leg_in = np.column_stack([x[b] - x[a], y[b] - y[a]])
        leg_out = np.column_stack([x[c] - x[b], y[c] - y[b]])
        cos_turn = np.einsum("ij,ij->i", leg_in, leg_out) / np.maximum(
            np.linalg.norm(leg_in, axis=1) * np.linalg.norm(leg_out, axis=1), 1e-9
        )
        reversed_ = cos_turn < np.cos(np.radians(SPIKE_TURN_DEG))
        # both legs jump, off the motion the phone reported (or, without it, long): a burst's edge has
        # one leg along the track
        miss_in = np.hypot(*(leg_in - (doppler[a] + doppler[b]) / 2.0 * (t[b] - t[a])[:, None]).T)
        miss_out = np.hypot(*(leg_out - (doppler[b] + doppler[c]) / 2.0 * (t[c] - t[b])[:, None]).T)
        miss_in = np.where(np.isnan(miss_in), np.linalg.norm(leg_in, axis=1), miss_in)
        miss_out = np.where(np.isnan(miss_out), np.linalg.norm(leg_out, axis=1), miss_out)
        both = np.minimum(miss_in, miss_out) > SPIKE_MIN_M
        bad = np.flatnonzero((off > limit) & reversed_ & both & (t[c] - t[a] <= SPIKE_MAX_SPAN_S))
        if len(bad) == 0:
            return spike
        spike[b[bad[np.argmax(off[bad] - limit[bad])]]] = True


def gps_bursts(gps: pd.DataFrame) -> tuple[np.ndarray, int]:
    """(N, 2) east/north offset of each fix inside a burst (zero elsewhere) and the number of bursts.

    A burst is multipath's step: the fixes jump by metres between one second and the next, stay off by
    about that much, and jump back. Each step is compared with the motion the phone reported for it
    (Doppler speed and bearing, which multipath leaves alone) or, where it reported none, the median
    step of its neighbours (with slack for turns); a step more than JUMP_MIN_M off is a jump. Jumps
    within BURST_MAX_S whose sum undoes the first (to BURST_RETURN_SHARE of it) bound a burst, two
    overlapping bursts included; the fixes between sit off by the jumps so far. A fix off and back at
    once is a spike (clean_gps drops those first, :func:`gps_spikes`), never part of a burst. A jump
    with no return stays (a receiver's reset: which side is right is unknown) unless it cuts off
    BURST_END_MAX_S or less at the track's start or end, judged against the Doppler (fixes before the
    receiver settled, a burst the ride's end cut short): the longer side is believed. One burst at a
    time, the earliest first, on the corrected track.
    """
    n = len(gps)
    offsets = np.zeros((n, 2))
    if n < 3:
        return offsets, 0
    t = gps["time_s"].to_numpy(dtype=float)
    x, y = local_xy_m(gps["lat"].to_numpy(), gps["lon"].to_numpy(), gps["lat"].iat[0], gps["lon"].iat[0])
    dt = np.diff(t)
    doppler = _doppler_mps(gps)
    reported = (doppler[:-1] + doppler[1:]) / 2.0 * dt[:, None]
    known = ~np.isnan(reported).any(axis=1)
    miss_m = np.hypot(*(np.diff(np.column_stack([x, y]), axis=0) - reported).T)[known]
    if len(miss_m) and (miss_m > JUMP_MIN_M).mean() > DOPPLER_MAX_JUMP_SHARE:  # not Doppler: km/h, a compass
        known[:] = False
    n_bursts = 0
    for _ in range(n):
        step = np.diff(np.column_stack([x, y]) - offsets, axis=0)
        # the neighbours' steps stand in where the Doppler is missing (none to compute where it is not)
        neighbours = (
            np.zeros_like(step) if known.all() else _neighbour_median_velocity(step, dt) * dt[:, None]
        )
        residual = step - np.where(known[:, None], reported, neighbours)
        size = np.hypot(residual[:, 0], residual[:, 1])
        slack = np.where(known, 0.0, 1.5 * np.hypot(neighbours[:, 0], neighbours[:, 1]))
        jumps = np.flatnonzero((size > JUMP_MIN_M + slack) & (dt <= SPIKE_MAX_SPAN_S))
        back = np.flatnonzero(np.diff(jumps) == 1)  # a jump and the next step's: one fix off and back?
        spike = np.hypot(
            *(residual[jumps[back]] + residual[jumps[back + 1]]).T
        ) <= BURST_RETURN_SHARE * np.maximum(size[jumps[back]], size[jumps[back + 1]])
        jumps = np.setdiff1d(jumps, np.r_[jumps[back[spike]], jumps[back[spike] + 1]])  # not gps_spikes' turn
        burst = _first_burst(t, residual, size, jumps)
        # a jump whose neighbour steps are off too is no step: the positions drift from the Doppler
        # (the track's first and last steps have a neighbour on one side only)
        before = np.where(jumps > 0, size[np.maximum(jumps - 1, 0)], 0.0)
        after = np.where(jumps < n - 2, size[np.minimum(jumps + 1, n - 2)], 0.0)
        calm = np.maximum(before, after) < JUMP_MIN_M / 2
        alone = jumps[calm & known[jumps]]
        if burst is not None:
            for (start, stop), level in burst:
                offsets[start + 1 : stop + 1] += level
        elif len(alone) and t[alone[0]] - t[0] <= BURST_END_MAX_S:  # the start sat off
            offsets[: alone[0] + 1] -= residual[alone[0]]
        elif len(alone) and t[-1] - t[alone[-1] + 1] <= BURST_END_MAX_S:  # the end sat off
            offsets[alone[-1] + 1 :] += residual[alone[-1]]
        else:
            break
        n_bursts += 1
    return offsets, n_bursts


def _first_burst(
    t: np.ndarray, residual: np.ndarray, size: np.ndarray, jumps: np.ndarray
) -> list[tuple[tuple[int, int], np.ndarray]] | None:
    """The earliest run of jumps (steps) that undoes its first, at its first return to the track:
    ((first step, last fix), level) per stretch between its jumps."""
    for a, i in enumerate(jumps):
        total = residual[i].copy()
        for b in range(a + 1, len(jumps)):
            j = jumps[b]
            if t[j + 1] - t[i + 1] > BURST_MAX_S:
                break
            total += residual[j]
            if np.hypot(*total) > BURST_RETURN_SHARE * size[i]:  # the jump out is not undone yet
                continue
            if j - i < 2:  # one fix off and back: a spike (gps_spikes drops it)
                break
            run = jumps[a : b + 1]
            levels = np.cumsum(residual[run[:-1]], axis=0) - total / 2.0
            return [
                ((int(k), int(k2)), level) for k, k2, level in zip(run[:-1], run[1:], levels, strict=True)
            ]
    return None


def _doppler_mps(gps: pd.DataFrame) -> np.ndarray:
    """(N, 2) east/north velocity the phone reported (speed and bearing); NaN where it reported none."""
    motion = gps.reindex(columns=["speed_mps", "bearing_deg"])
    speed = motion["speed_mps"].to_numpy(dtype=float)
    bearing = np.radians(motion["bearing_deg"].to_numpy(dtype=float))
    doppler = np.column_stack([speed * np.sin(bearing), speed * np.cos(bearing)])
    doppler[np.isnan(bearing) & (speed < 1.0)] = 0.0  # phones report no course at walking pace
    return doppler


def _neighbour_median_velocity(step: np.ndarray, dt: np.ndarray, half_width: int = 3) -> np.ndarray:
    """Per step, the median velocity of the ``half_width`` steps either side of it (itself left out)."""
    velocity = step / np.maximum(dt, 1e-9)[:, None]
    if len(step) < 2:
        return np.zeros_like(velocity)
    padded = np.pad(velocity, ((half_width, half_width), (0, 0)), constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half_width + 1, axis=0).copy()
    windows[:, :, half_width] = np.nan  # (steps, 2, window): leave the step itself out
    return np.nanmedian(windows, axis=2)


def _shifted(gps: pd.DataFrame, offsets_m: np.ndarray) -> pd.DataFrame:
    """The fixes moved by east/north ``offsets_m`` (the inverse of :func:`local_xy_m` about the first fix)."""
    lat0 = float(gps["lat"].iat[0])
    out = gps.copy()
    out["lat"] = gps["lat"] + np.degrees(offsets_m[:, 1] / EARTH_RADIUS_M)
    out["lon"] = gps["lon"] + np.degrees(offsets_m[:, 0] / (EARTH_RADIUS_M * np.cos(np.radians(lat0))))
    return out


def clean_sensor(series: pd.DataFrame, source: str) -> tuple[pd.DataFrame | None, list[str]]:
    """Like clean_gps for a time,x,y,z series; an unusable series is dropped (reported), not fatal."""
    series = series.reindex(columns=list(SENSOR_COLUMNS))
    values = series[["x", "y", "z"]].abs()
    bad = series.isna().any(axis=1) | ~(values <= MAX_SENSOR_VALUE).all(axis=1)
    problems = []
    if bad.any():
        problems.append(
            f"{source}: dropped {int(bad.sum())} rows with missing, non-numeric or impossible "
            f"(beyond ±{MAX_SENSOR_VALUE:g}) values"
        )
    series = series[~bad]
    if series.empty:
        return None, [*problems, f"{source}: no usable rows; the series is ignored"]
    try:
        series, more = _timeline(series, source, "sensor")
    except TourFormatError as exc:  # a sensor is optional: a series that is no recording is left out
        return None, [*problems, f"{exc}; the series is ignored"]
    return series, problems + more


def _timeline(table: pd.DataFrame, source: str, what: str) -> tuple[pd.DataFrame, list[str]]:
    """The rows in time order, of one recording (strays dropped), each time once; every repair a
    problem line; TourFormatError when they still span more than MAX_SPAN_S."""
    problems = []
    times = table["time_s"].to_numpy()
    if (np.diff(times) < 0).any():
        problems.append(f"{source}: {what} rows were not in time order; sorted them")
        table = table.sort_values("time_s", kind="stable")
    table, stray = _one_recording(table)
    if stray:
        problems.append(
            f"{source}: dropped {stray} {what} rows more than {MAX_TIME_GAP_S / 3600:.0f} h from the "
            "others' times (a clock not yet set when they were logged?)"
        )
    span_s = float(table["time_s"].iloc[-1] - table["time_s"].iloc[0]) if len(table) else 0.0
    if span_s > MAX_SPAN_S:
        raise TourFormatError(
            f"{source}: its {what} times span {span_s / 86400:.0f} days; a tour is one recording: check "
            "the clock of its rows (or split it into tours)"
        )
    repeated = table["time_s"].duplicated()
    if repeated.any():
        problems.append(f"{source}: dropped {int(repeated.sum())} {what} rows with a repeated timestamp")
        table = table[~repeated]
    return table.reset_index(drop=True), problems


def _with_motion(gps: pd.DataFrame) -> pd.DataFrame:
    """Fill speed_mps where unknown and add the stable course_deg, both from the smoothed velocity.

    Velocity is differentiated from the raw fixes (exact for steady motion, any sampling) and then
    smoothed: averaging velocity vectors cancels the random jitter of a stopped rider's fixes.
    """
    t = gps["time_s"].to_numpy()
    x, y = local_xy_m(gps["lat"].to_numpy(), gps["lon"].to_numpy(), gps["lat"].iat[0], gps["lon"].iat[0])
    if len(t) > 1:
        sigma = VELOCITY_SMOOTH_S / max(float(np.median(np.diff(t))), 1e-3)
        vx = gaussian_filter1d(np.gradient(x, t), sigma, mode="nearest")
        vy = gaussian_filter1d(np.gradient(y, t), sigma, mode="nearest")
    else:
        vx = vy = np.zeros(1)
    gps = gps.copy()
    gps["speed_mps"] = gps["speed_mps"].fillna(pd.Series(np.hypot(vx, vy), index=gps.index))
    course = np.degrees(np.arctan2(vx, vy)) % 360.0
    given = gps["bearing_deg"].to_numpy()
    course = np.where(np.isnan(given), course, given % 360.0)
    gps["course_deg"] = heading_series(course, gps["speed_mps"].to_numpy())
    return gps


def interpolate_frames(gps: pd.DataFrame, times_s: np.ndarray) -> pd.DataFrame:
    """lat, lon, speed_mps, heading_deg, gps_accuracy_m at ``times_s`` (inside the GPS time range)."""
    t = gps["time_s"].to_numpy()

    def lin(col: str) -> np.ndarray:
        return np.interp(times_s, t, gps[col].to_numpy(dtype=float))

    return pd.DataFrame(
        {
            "lat": lin("lat"),
            "lon": lin("lon"),
            "speed_mps": lin("speed_mps"),
            "heading_deg": interp_circular_deg(times_s, t, gps["course_deg"].to_numpy()),
            "gps_accuracy_m": lin("accuracy_m"),
        }
    )


def _one_recording(table: pd.DataFrame) -> tuple[pd.DataFrame, int]:
    """``table`` (time-sorted) without the stray rows a phone logs before its clock is set (the year
    2000, epoch 0), and how many: parts of it more than MAX_TIME_GAP_S from the rest that hold at most
    STRAY_MAX_ROWS rows or STRAY_MAX_SHARE of the largest part's. A day of a multi-day ride is no
    stray; a timeline spanning decades would leave the filter's resampling nothing of the ride."""
    times = table["time_s"].to_numpy(dtype=float)
    if len(times) < 2:
        return table, 0
    part = np.concatenate([[0], np.cumsum(np.diff(times) > MAX_TIME_GAP_S)])
    if part[-1] == 0:
        return table, 0
    size = np.bincount(part)
    stray = (size <= STRAY_MAX_ROWS) | (size < STRAY_MAX_SHARE * size.max())
    stray[size.argmax()] = False  # the recording itself, however short
    keep = ~stray[part]
    return table[keep], int((~keep).sum())
