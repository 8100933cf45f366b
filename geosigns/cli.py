"""The ``geosigns`` command line: thin click commands over the library.

The CLI owns logging (-v/-q) and exit codes: usage errors exit 2 (click), data/runtime errors
(GeosignsError) exit 1 with a one-line message. No pipeline logic lives here.
"""

from __future__ import annotations

import functools
import logging
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import click

from geosigns import __version__
from geosigns.errors import GeosignsError

F = TypeVar("F", bound=Callable[..., Any])
log = logging.getLogger("geosigns")


def fail_cleanly(func: F) -> F:
    """Turn expected errors into a one-line message and exit code 1."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except GeosignsError as exc:
            click.echo(f"Error: {exc}", err=True)
            sys.exit(1)
        except KeyboardInterrupt:
            click.echo("Interrupted.", err=True)
            sys.exit(130)

    return wrapper  # type: ignore[return-value]


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="geosigns")
@click.option("-v", "--verbose", count=True, help="More log output (repeatable).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors.")
def cli(verbose: int, quiet: bool) -> None:
    """Map cyclists' traffic signs from recorded bicycle rides."""
    level = (
        logging.ERROR
        if quiet
        else (logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING)
    )
    logging.basicConfig(
        level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr, force=True
    )


@cli.group()
def train() -> None:
    """Train models (feature network, forest)."""


@cli.group()
def evaluate() -> None:
    """Evaluate models on benchmark data."""


# ---- commands are added below, one small function each, grouped by stage ----------------------------
# ingest / filter: inspect, filter
# detect: train features, evaluate features, train forest, detect
# localize: localize, simulate
# pipeline: process


def main() -> None:
    cli()
