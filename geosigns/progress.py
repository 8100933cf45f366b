"""Progress bars for long loops: on stderr, only on a terminal, and silenced by ``geosigns -q``."""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def progress(items: Iterable[T], desc: str, unit: str = "it") -> Iterator[T]:
    """``items`` wrapped in a bar; -q (log level above WARNING) turns it off, as does a non-terminal."""
    quiet = not logging.getLogger("geosigns").isEnabledFor(logging.WARNING)
    # disable=None lets tqdm switch itself off when stderr is not a TTY (pipes, CI, CliRunner)
    yield from tqdm(items, desc=desc, unit=unit, disable=True if quiet else None, leave=False)
