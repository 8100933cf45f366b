"""Click options shared by several commands (rasterio's ``rio/options.py`` pattern)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])


class FiniteFloatRange(click.FloatRange):
    """click's FloatRange without NaN (which passes any range) and ±inf (unless ``allow_inf``: a
    setting where inf means no limit): usage errors (exit 2), not a number the library refuses later
    (exit 1) or, worse, a run on a NaN setting."""

    def __init__(self, *args: Any, allow_inf: bool = False, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.allow_inf = allow_inf

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        number = super().convert(value, param, ctx)
        if math.isnan(number) or (math.isinf(number) and not self.allow_inf):
            self.fail(f"{value!r} is not a {'number' if self.allow_inf else 'finite number'}", param, ctx)
        return number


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
seed_opt = click.option(  # numpy's and scikit-learn's seeds are 32 bits
    "--seed", type=click.IntRange(0, 2**32 - 1), default=0, show_default=True
)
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
features_opt = click.option(
    "--features",
    "features_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Feature network CNN^F to start from (default: the shipped GTSRB one).",
)
images_opt = click.option(
    "--images",
    "image_root",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="Folder the --boxes image paths are relative to (default: the CSV's folder).",
)
false_box_budget_opt = click.option(
    "--false-box-budget",
    type=FiniteFloatRange(min=0),
    default=0.05,  # geosigns.train.thresholds.FALSE_BOX_BUDGET (the CLI does not import training)
    show_default=True,
    help="False boxes per sign-free validation frame (all classes) that t_c may leave; raises t_c above "
    "the F1 cut where they keep more. List sign-free frames in --validation (image only) in a folder "
    "of their own: a folder without any box is what counts as sign-free.",
)
t_c_shrink_opt = click.option(
    "--t-c-shrink",
    "shrink_boxes",
    type=FiniteFloatRange(min=0),
    default=20.0,  # geosigns.train.thresholds.SHRINK_BOXES (the CLI does not import training)
    show_default=True,
    help="With validation frames: each class's best-F1 t_c is shrunk toward the best-F1 cut of all "
    "classes pooled; a class with this many validation boxes weighs half (0: each class alone, the "
    "paper's best F1).",
)


def t_c_beta_opt(default: float) -> Callable[[F], F]:
    """``--t-c-beta``: each training recipe has its own default (the CLI does not import training)."""
    return click.option(
        "--t-c-beta",
        "t_c_beta",
        type=FiniteFloatRange(min=0, min_open=True),
        default=default,
        show_default=True,
        help="With validation frames: t_c by the best F-beta; 1 is best F1, 2 weighs recall twice (the "
        "shipped and the GTSDB-10 models' rule: fusion maps a sign seen once only at a high score, so a "
        "missed sign costs more than a false box).",
    )


validation_images_opt = click.option(
    "--validation-images",
    "validation_root",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="Folder the --validation image paths are relative to (default: the CSV's folder).",
)
model_output_opt = click.option(
    "-o",
    "--output",
    "out_path",
    required=True,
    type=click.Path(path_type=Path),
    help="Model folder (or a .safetensors file).",
)
