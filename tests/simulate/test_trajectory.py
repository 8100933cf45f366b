"""Rider trajectories from real rides, and the Gauss–Markov series the simulator draws from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from geosigns.errors import TourFormatError
from geosigns.simulate.trajectory import gauss_markov, ride_trajectory


def _simra_file(path: Path, n_fixes: int = 40) -> Path:
    """A tiny SimRa ride riding east at ~5 m/s, GPS every 3 s, sensor rows between."""
    t0 = 1_612_636_748_000
    rows = []
    for i in range(n_fixes * 3):
        ms = t0 + i * 1000
        if i % 3 == 0:
            lon = 13.4 + (i * 5.0) / (111_320 * np.cos(np.radians(52.5)))
            rows.append(f"52.5,{lon:.8f},0.1,0.2,9.8,{ms},5.0,0,0,0,,,,")
        else:
            rows.append(f",,0.1,0.2,9.8,{ms},,0,0,0,,,,")
    header = (
        "lat,lon,X,Y,Z,timeStamp,acc,a,b,c,"
        "obsDistanceLeft1,obsDistanceLeft2,obsDistanceRight1,obsDistanceRight2,obsClosePassEvent"
    )
    incidents = (
        "key,lat,lon,ts,bike,childCheckBox,trailerCheckBox,pLoc,incident,i1,i2,i3,i4,i5,i6,i7,i8,i9,scary"
    )
    path.write_text(
        f"72#1\n{incidents},desc,i10\n=========================\n72#1\n{header}\n" + "\n".join(rows) + "\n"
    )
    return path


def test_ride_trajectory_follows_the_fixes(tmp_path: Path) -> None:
    traj = ride_trajectory(_simra_file(tmp_path / "ride"))
    t = np.arange(10.0, 100.0, 1.0)
    assert np.median(traj.speed_mps(t)) == pytest.approx(5.0, rel=0.05)
    assert np.median(traj.heading_deg(t)) == pytest.approx(90.0, abs=2.0)


def test_a_real_ride_gets_a_grey_frame_every_second_of_its_gps_span(tmp_path: Path) -> None:
    from geosigns.ingest import load_tour
    from geosigns.simulate.writer import ride_with_placeholder_frames

    ride = _simra_file(tmp_path / "ride")
    n = ride_with_placeholder_frames(ride, tmp_path / "tour")
    tour = load_tour(tmp_path / "tour")
    assert n == len(tour.frames) == 117  # 40 fixes 3 s apart: 117 s of GPS
    assert tour.source == "simra" and tour.accelerometer is not None


def test_gauss_markov_is_time_correlated_with_the_given_sigma() -> None:
    series = gauss_markov(np.random.default_rng(1), 40_000, 1.0, 2.0, 30.0)
    lag1 = np.corrcoef(series[:-1], series[1:])[0, 1]
    assert lag1 == pytest.approx(np.exp(-1 / 30), abs=0.01)
    assert series.std() == pytest.approx(2.0, rel=0.1)


def test_a_ride_with_a_clock_jump_is_refused_not_sampled(tmp_path: Path) -> None:
    """A timeStamp jumping by 10^12 ms had been sampled at 10 Hz throughout: 74.5 GiB, an internal error."""
    path = _simra_file(tmp_path / "ride")
    lines = path.read_text().splitlines()
    last = lines[-3].split(",")  # the last GPS fix's row
    last[5] = str(int(last[5]) + 10**12)
    path.write_text("\n".join([*lines[:-3], ",".join(last)]) + "\n")
    with pytest.raises(
        TourFormatError, match=r"its GPS fixes span \d+ h; a simulated tour follows one ride of"
    ):
        ride_trajectory(path)
