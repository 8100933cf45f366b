"""Reading the tour's CSV files: case-insensitive column names, the missing column named in the error."""

from __future__ import annotations

import difflib
import os
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from geosigns.errors import TourFormatError


def present(path: Path) -> bool:
    """Whether a tour file is there. A link to nothing is an error, not an absent file: it would drop a
    sensor, the camera's settings or the frame times without a word."""
    if path.exists():
        if not (path.is_file() or path.is_dir()):  # a FIFO or a device: reading it would wait forever
            raise TourFormatError(f"{path} is no regular file; replace it with the file itself")
        return True
    if path.is_symlink():
        raise TourFormatError(f"{path} is a link to nothing ({os.readlink(path)}); fix the link or remove it")
    return False


def read_csv_table(path: Path, required: Sequence[str], optional: Sequence[str] = ()) -> pd.DataFrame:
    """The required and present optional columns of a CSV, as text, with lower-case names.

    Values stay text so that each caller can report non-numeric cells instead of failing on them.
    """
    try:
        raw = pd.read_csv(path, dtype=str, skipinitialspace=True, keep_default_na=False)
    except FileNotFoundError as exc:
        raise TourFormatError(f"{path} not found; see docs/tour-format.md") from exc
    except pd.errors.EmptyDataError as exc:
        raise TourFormatError(f"{path} is empty; it needs a header line {','.join(required)}") from exc
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        fix = (
            "save it as UTF-8 text"
            if isinstance(exc, UnicodeDecodeError)
            else "every row needs as many comma-separated fields as the header; see docs/tour-format.md"
        )
        raise TourFormatError(f"{path} is not a readable CSV file ({reason}); {fix}") from exc
    header = [str(c) for c in raw.columns]
    raw.columns = [c.strip().lower() for c in header]
    used = {*required, *optional}
    twice = [c for c in dict.fromkeys(raw.columns) if c in used and list(raw.columns).count(c) > 1]
    if twice:
        same = [h for h in header if h.strip().lower() == twice[0]]
        raise TourFormatError(
            f"{path.name}: columns {' and '.join(map(repr, same))} are one column to geosigns (names match "
            "case-insensitively); keep one of them"
        )
    missing = [c for c in required if c not in raw.columns]
    if missing:
        found = ", ".join(raw.columns) or "none"
        hint = _did_you_mean(missing[0], list(raw.columns))
        raise TourFormatError(
            f"{path.name}: missing column {missing[0]!r}{hint} (found: {found}); see docs/tour-format.md"
        )
    keep = [*required, *(c for c in optional if c in raw.columns)]
    return raw[keep].replace("", pd.NA)


def numeric(column: pd.Series) -> pd.Series:
    """Float values; cells that are not numbers become NaN (the caller counts and reports them)."""
    return pd.to_numeric(column, errors="coerce").astype(float)


def _did_you_mean(name: str, candidates: list[str]) -> str:
    close = difflib.get_close_matches(name, candidates, n=1)
    return f" (is {close[0]!r} a misspelling?)" if close else ""
