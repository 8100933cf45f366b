import numpy as np
import pandas as pd
import pytest

from geosigns.errors import TourFormatError
from geosigns.ingest.timeparse import parse_times

T_S = 1_714_550_400.0  # 2024-05-01T08:00:00Z


def test_numbers_are_seconds_or_milliseconds_by_magnitude() -> None:
    times = parse_times(pd.Series(["1714550400", "1714550400500", "1714550400.25", ""]), "t")
    np.testing.assert_allclose(times[:3], [T_S, T_S + 0.5, T_S + 0.25])
    assert np.isnan(times[3])


def test_iso_8601_with_any_offset() -> None:
    times = parse_times(
        pd.Series(["2024-05-01T10:00:00+02:00", "2024-05-01T08:00:00.5Z", "2024-05-01 07:00:01-01:00"]), "t"
    )
    np.testing.assert_allclose(times, [T_S, T_S + 0.5, T_S + 1])
    # a space before the offset (pandas reads it; the check had asked to append the offset it has)
    np.testing.assert_allclose(parse_times(pd.Series(["2024-05-01T10:00:00.25 +02:00"]), "t"), [T_S + 0.25])


def test_a_year_nanoseconds_cannot_hold_is_a_time_like_any_other() -> None:
    """pandas reads 2300 or 1600 at a coarser unit; subtracting a nanosecond epoch had been an internal
    error. The time is read (a row far from the others' times is then dropped as a clock not yet set)."""
    times = parse_times(
        pd.Series(["2300-01-01T00:00:00Z", "1600-01-01T00:00:00Z", "2024-05-01T08:00:00Z"]), "t"
    )
    np.testing.assert_allclose(times, [10_413_792_000.0, -11_676_096_000.0, T_S])


def test_iso_without_offset_is_refused() -> None:
    with pytest.raises(TourFormatError, match=r"gps.csv column 'time': .* has no UTC offset"):
        parse_times(pd.Series(["2024-05-01T10:00:00"]), "gps.csv column 'time'")


def test_unreadable_time_is_named() -> None:
    with pytest.raises(TourFormatError, match="cannot read time 'soon'"):
        parse_times(pd.Series(["2024-05-01T10:00:00Z", "soon"]), "frames.csv column 'time'")
