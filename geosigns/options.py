"""Click options shared by several commands (rasterio's ``rio/options.py`` pattern)."""

from __future__ import annotations

from pathlib import Path

import click

tour_dir_arg = click.argument(
    "tour_dir", type=click.Path(exists=True, file_okay=False, dir_okay=True, path_type=Path)
)
format_opt = click.option(
    "--format",
    "fmt",
    type=click.Choice(["text", "json"]),
    default="text",
    show_default=True,
    help="Output format.",
)
force_opt = click.option("--force", is_flag=True, help="Redo work already done and overwrite outputs.")
model_opt = click.option(
    "--model",
    "model_path",
    type=click.Path(exists=True, path_type=Path),
    default=None,
    help="Detector model file or folder (default: the model shipped with geosigns).",
)
device_opt = click.option(
    "--device",
    type=click.Choice(["auto", "cpu", "cuda"]),  # geosigns.detect.device.DEVICE_CHOICES, without torch
    default="auto",
    show_default=True,
    help="Where the detector network runs: auto picks a CUDA GPU when torch sees one, else the CPU.",
)
catalogue_opt = click.option(
    "--catalogue",
    "catalogue_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Sign catalogue TOML (default: the built-in German one).",
)
