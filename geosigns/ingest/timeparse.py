"""One rule for every clock a tour contains, so all sources meet on Unix epoch seconds (UTC).

* a number is Unix epoch time: milliseconds when its magnitude is above 1e11, else seconds
  (1e11 s lies in the year 5138 and 1e11 ms in 1973, so no plausible recording is ambiguous);
* text is ISO 8601 and must carry an offset (``Z`` or ``±HH:MM``): a clock without a zone cannot be
  matched against GPS time.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from geosigns.errors import TourFormatError

MS_THRESHOLD = 1e11
_OFFSET_AT_END = (
    r"\d{2}:\d{2}(?::\d{2}(?:[.,]\d+)?)?\s?(?:Z|[+-]\d{2}(?::?\d{2})?)$"  # pandas reads " +02:00" too
)


def epoch_from_numbers(values: np.ndarray) -> np.ndarray:
    """Epoch seconds from epoch seconds or milliseconds, decided per value by magnitude."""
    values = np.asarray(values, dtype=float)
    return np.where(np.abs(values) > MS_THRESHOLD, values / 1000.0, values)


def parse_times(values: pd.Series, where: str) -> np.ndarray:
    """Epoch seconds (float, NaN for empty cells) from a column of numbers or ISO 8601 strings.

    ``where`` names the file and column for the error message.
    """
    text = values.astype("string").str.strip()
    present = text.notna() & (text != "")
    numeric = pd.to_numeric(text.where(present), errors="coerce")
    out = np.full(len(values), np.nan)
    is_number = numeric.notna().to_numpy()
    out[is_number] = epoch_from_numbers(numeric.to_numpy(dtype=float)[is_number])
    out[~np.isfinite(out)] = np.nan  # 'inf' reads as a number, and is no time
    iso_mask = present.to_numpy() & ~is_number
    if iso_mask.any():
        iso = text[iso_mask]
        parsed = pd.to_datetime(iso, format="ISO8601", utc=True, errors="coerce")
        if parsed.isna().any():
            raise TourFormatError(
                f"{where}: cannot read time {iso[parsed.isna()].iloc[0]!r}; use ISO 8601 with an offset "
                "(2024-05-01T10:00:00+02:00) or Unix epoch seconds/milliseconds"
            )
        naive = ~iso.str.contains(_OFFSET_AT_END, regex=True)
        if naive.any():
            example = iso[naive].iloc[0]
            raise TourFormatError(
                f"{where}: time {example!r} has no UTC offset; write e.g. {example}Z or {example}+02:00"
            )
        # in microseconds: pandas reads a year past 2262 (or before 1677) at a unit nanoseconds cannot hold
        utc = parsed.dt.tz_localize(None).to_numpy().astype("datetime64[us]")
        out[iso_mask] = utc.astype(np.int64) / 1e6
    return out
