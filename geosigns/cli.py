"""The ``geosigns`` command line: thin click commands over the library.

The CLI owns logging (-v/-q) and exit codes: usage errors exit 2 (click), data/runtime errors
(GeosignsError) exit 1 with a one-line message. No pipeline logic lives here. Options that set a stage
config value (``--t-min``, ``--min-turn-deg``, ...) take their click type from
``geosigns.config.option_type``: the range tour.toml is checked against, so out of range they are usage
errors.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import shlex
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from geosigns import __version__
from geosigns.config import DetectConfig, FilterConfig, option_type
from geosigns.errors import GeosignsError, OutputExistsError, UsageError
from geosigns.options import (
    FiniteFloatRange,
    catalogue_opt,
    device_opt,
    false_box_budget_opt,
    features_opt,
    force_opt,
    format_opt,
    images_opt,
    model_opt,
    model_output_opt,
    seed_opt,
    t_c_beta_opt,
    t_c_shrink_opt,
    tour_dir_arg,
    validation_images_opt,
)

COMBINE_CHOICES = ["forest", "head", "mean", "geomean"]
"""geosigns.detect.fcn.COMBINE_MODES, spelled out: the CLI imports torch only once a command runs."""

F = TypeVar("F", bound=Callable[..., Any])
log = logging.getLogger("geosigns")


def fail_cleanly(func: F) -> F:
    """Turn errors into a one-line message and exit code 1: the library's (GeosignsError: what to do),
    the system's (OSError: which file), and a bug's, which names itself as one (with -v: its traceback)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except GeosignsError as exc:
            click.echo(f"Error: {_one_line(exc)}", err=True)
            sys.exit(2 if isinstance(exc, UsageError) else 1)
        except KeyboardInterrupt:
            click.echo("Interrupted.", err=True)
            sys.exit(130)
        except OSError as exc:  # a folder where a file goes, a full disk: say which file and why
            where = f" {exc.filename}" if exc.filename else ""
            click.echo(f"Error: cannot read or write{where}: {_one_line(exc.strerror or exc)}", err=True)
            sys.exit(1)
        except (click.ClickException, click.exceptions.Exit, click.Abort):
            raise  # usage errors (exit 2) and click's own exits
        except Exception as exc:
            if log.isEnabledFor(logging.INFO):
                raise  # -v: the traceback, for the report
            click.echo(
                f"Error: internal error ({type(exc).__name__}: {_one_line(exc)}); a bug in geosigns: please "
                "report it with the traceback that -v prints",
                err=True,
            )
            sys.exit(1)

    return wrapper  # type: ignore[return-value]


def _one_line(message: object) -> str:
    """A message on one line: a library's own (a CSV parser's, torch's) may carry its newlines along."""
    return " ".join(part.strip() for part in str(message).splitlines() if part.strip())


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
    # libraries' Python warnings (numpy on a degenerate input, geopandas on a hand-edited layer) are for
    # debugging: with -v, as log lines; geosigns says what matters to the user in its own words
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.WARNING if verbose else logging.CRITICAL)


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
# compare: compare


# ingest / filter: inspect, filter ------------------------------------------------------------------


@cli.command()
@tour_dir_arg
@format_opt
@fail_cleanly
def inspect(tour_dir: Path, fmt: str) -> None:
    """What a tour holds: frames, duration, sensor rates, GPS accuracy, camera, filter plan, problems."""
    from geosigns.filter import filter_frames, filter_report
    from geosigns.ingest import load_tour, load_tour_config
    from geosigns.ingest.summary import format_summary, summarize_tour

    tour = load_tour(tour_dir)
    summary = summarize_tour(tour)
    report = filter_report(filter_frames(tour, load_tour_config(tour_dir).filter))
    summary["filter"] = {k: report[k] for k in ("mode", "cues", "frames", "kept", "reduction_factor")}
    click.echo(json.dumps(summary, indent=2) if fmt == "json" else format_summary(summary))


FRAMES_HELP = (
    "Frame selection, over tour.toml [filter] mode: adaptive (the cues per tour, to the target "
    "reduction, with a floor), motion (the paper's fixed thresholds), all (every frame)."
)


@cli.command("filter")
@tour_dir_arg
@format_opt
@click.option("--frames", "mode", type=option_type(FilterConfig, "mode"), default=None, help=FRAMES_HELP)
@click.option(
    "--min-distance-m",
    type=option_type(FilterConfig, "dedup_min_distance_m"),
    default=None,
    help="De-duplicate: keep a frame only if the rider moved this far since the last kept one.",
)
@click.option(
    "--min-turn-deg",
    type=option_type(FilterConfig, "dedup_min_turn_deg"),
    default=None,
    help="De-duplicate: ...or turned this much (either suffices).",
)
@click.option(
    "-o",
    "--output",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Also write frames.csv and filter.csv there, as `process -o` would (and reuses).",
)
@force_opt
@fail_cleanly
def filter_command(
    tour_dir: Path,
    fmt: str,
    mode: str | None,
    min_distance_m: float | None,
    min_turn_deg: float | None,
    out_dir: Path | None,
    force: bool,
) -> None:
    """Which frames the filter keeps, and why (speed_drop, bump, floor, time)."""
    from geosigns.filter import filter_report, format_filter_report
    from geosigns.pipeline import filter_tour

    given = {"mode": mode, "dedup_min_distance_m": min_distance_m, "dedup_min_turn_deg": min_turn_deg}
    overrides = {k: v for k, v in given.items() if v is not None}
    report = filter_report(filter_tour(tour_dir, out_dir, overrides=overrides, force=force))
    click.echo(json.dumps(report, indent=2) if fmt == "json" else format_filter_report(report))


# detect: features -----------------------------------------------------------------------------------


def _class_list(ctx: click.Context, param: click.Parameter, value: str) -> tuple[int, ...]:
    try:
        ids = tuple(sorted({int(v) for v in value.split(",") if v.strip()}))
    except ValueError:
        raise click.BadParameter("give comma-separated GTSRB class ids, e.g. 1,2,11") from None
    if any(not 0 <= i <= 42 for i in ids):  # an id GTSRB lacks would exclude nothing, silently
        raise click.BadParameter(f"GTSRB class ids run from 0 to 42, not {', '.join(map(str, ids))}")
    return ids


def _validation_apart(box_csv: Path | None, validation_csv: Path | None) -> None:
    """Validation frames are never trained on: one file for both would tune t_c on training data."""
    if box_csv is not None and validation_csv is not None and box_csv.resolve() == validation_csv.resolve():
        raise click.UsageError(
            f"--validation is the --boxes file ({box_csv}): t_c would be tuned on the frames trained on; "
            "give frames of their own"
        )


@train.command("features")
@click.option(
    "--gtsrb",
    "gtsrb_dir",
    required=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="GTSRB root (Kaggle layout with Train.csv, or official with Final_Training/).",
)
@click.option("--exclude-classes", default="", callback=_class_list, help="GTSRB class ids to leave out.")
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="Default: the shipped recipe's.")
@seed_opt
@click.option("--threads", type=click.IntRange(1, 1024), default=2, show_default=True, help="CPU threads.")
@click.option("-o", "--output", "out_file", required=True, type=click.Path(dir_okay=False, path_type=Path))
@force_opt
@fail_cleanly
def train_features(
    gtsrb_dir: Path,
    exclude_classes: tuple[int, ...],
    epochs: int | None,
    seed: int,
    threads: int,
    out_file: Path,
    force: bool,
) -> None:
    """Train the feature network CNN^F on GTSRB and write it as a safetensors model file."""
    from geosigns.detect.features import save_feature_net
    from geosigns.train.feature_net import TrainConfig, train_feature_net

    if out_file.exists() and not force:
        raise OutputExistsError(f"{out_file} exists; pass --force to overwrite it")
    cfg = TrainConfig(seed=seed, exclude_classes=exclude_classes, n_threads=threads)
    if epochs is not None:
        cfg = dataclasses.replace(cfg, epochs=epochs)
    command = shlex.join(["geosigns", *sys.argv[1:]])
    net, info = train_feature_net(gtsrb_dir, cfg, command=command)
    save_feature_net(net, info, out_file)
    test = info.metadata["test"]
    click.echo(f"{out_file}: {test['classes']} classes, test accuracy {test['accuracy']:.4f} (n={test['n']})")


@evaluate.command("features")
@click.option(
    "--gtsrb",
    "gtsrb_dir",
    required=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="GTSRB root holding the test split.",
)
@click.option(
    "--model",
    "model_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Feature model file (default: the one shipped with geosigns).",
)
@format_opt
@fail_cleanly
def evaluate_features(gtsrb_dir: Path, model_path: Path | None, fmt: str) -> None:
    """Accuracy of the feature network's classifier on the GTSRB test images of its classes."""
    from geosigns.detect.features import load_feature_net
    from geosigns.train.feature_net import evaluate_feature_net
    from geosigns.train.gtsrb import CLASS_NAMES

    net, info = load_feature_net(model_path)
    result = evaluate_feature_net(net, info, gtsrb_dir)
    if fmt == "json":
        click.echo(json.dumps(result.to_dict(), indent=2))
        return
    click.echo(
        f"accuracy {result.accuracy:.4f} on {result.n} GTSRB test images ({len(info.class_ids)} classes)"
    )
    for pair in result.confused_pairs[:5]:
        true, predicted = CLASS_NAMES[pair["true"]], CLASS_NAMES[pair["predicted"]]
        click.echo(f"  {pair['count']:>4} x {pair['true']} {true} -> {pair['predicted']} {predicted}")


# detect: forest / detect ---------------------------------------------------------------------------


@train.command("forest")
@click.option(
    "--examples",
    "crop_dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Folder of crops: <class code>/*.jpg|png (DE_240 stands for DE:240; also background/, other/).",
)
@click.option(
    "--boxes",
    "box_csv",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="CSV image,x1,y1,x2,y2,class of boxes in full images (pixels).",
)
@images_opt
@click.option(
    "--backgrounds",
    "background_dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Street images without catalogue signs, for random background patches.",
)
@click.option("--n-background", type=click.IntRange(min=0), default=2000, show_default=True)
@catalogue_opt
@features_opt
@click.option("--trees", type=click.IntRange(min=1), default=100, show_default=True)
@click.option(
    "--balanced/--no-balanced",
    default=False,
    show_default=True,
    help="Class-balanced forest (class_weight=balanced_subsample).",
)
@click.option(
    "--combine",
    type=click.Choice(["auto", *COMBINE_CHOICES]),
    default="auto",
    show_default=True,
    help="forest: the paper's; head: a linear head alone; mean/geomean: head and forest averaged "
    "arithmetically / geometrically; auto: the one with the best validation mAP.",
)
@click.option(
    "--validation",
    "validation_csv",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Validation frames, a CSV like --boxes (a row with only 'image' is a frame without signs): "
    "t_c per class by best F1 (shrunk, see --t-c-shrink) and the --combine auto choice on them. "
    "Without it, on held-out examples (best F1).",
)
@validation_images_opt
@t_c_shrink_opt
@t_c_beta_opt(1.0)
@click.option(
    "--holdout",
    type=FiniteFloatRange(0, 1, min_open=True, max_open=True),
    default=0.2,
    show_default=True,
    help="Without --validation: the fraction of each class's examples held out to tune t_c.",
)
@click.option(
    "--mine-frames",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Hard negatives: run the detector on this many of the --boxes and --backgrounds images and "
    "retrain with its false boxes (away from every listed box) as background.",
)
@click.option("--mine-rounds", type=click.IntRange(min=1), default=1, show_default=True)
@click.option(
    "--mine-max",
    type=click.IntRange(min=1),
    default=1000,
    show_default=True,
    help="At most this many mined windows per round (the highest-scoring).",
)
@click.option(
    "--gate/--no-gate",
    default=False,
    show_default=True,
    help="Train a window gate (faster detection) on the --boxes images and their boxes.",
)
@click.option("--gate-epochs", type=click.IntRange(min=1), default=10, show_default=True)
@click.option(
    "--augment",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Jittered views added per example.",
)
@click.option(
    "--colour-cells/--no-colour-cells",
    default=False,
    show_default=True,
    help="Add a 4×4 grid of mean intensity and chromaticity to the CNN features (colours the feature "
    "network never had to tell apart).",
)
@click.option("--first-scale", type=FiniteFloatRange(0, 4, min_open=True), default=1.0, show_default=True)
@click.option("--n-scales", type=click.IntRange(1, 32), default=8, show_default=True)
@click.option("--scale-factor", type=FiniteFloatRange(1, 4, min_open=True), default=1.3, show_default=True)
@seed_opt
@model_output_opt
@force_opt
@fail_cleanly
def train_forest_command(
    crop_dir: Path | None,
    box_csv: Path | None,
    image_root: Path | None,
    background_dir: Path | None,
    n_background: int,
    catalogue_path: Path | None,
    features_path: Path | None,
    trees: int,
    balanced: bool,
    combine: str,
    augment: int,
    validation_csv: Path | None,
    validation_root: Path | None,
    shrink_boxes: float,
    t_c_beta: float,
    holdout: float,
    mine_frames: int,
    mine_rounds: int,
    mine_max: int,
    gate: bool,
    gate_epochs: int,
    colour_cells: bool,
    first_scale: float,
    n_scales: int,
    scale_factor: float,
    seed: int,
    out_path: Path,
    force: bool,
) -> None:
    """Train the few-shot detector from ~15 examples per class: forest (+ linear head) on CNN features,
    hard negatives, per-class thresholds t_c by F1, the head chosen on validation, optional gate."""
    from geosigns.detect import save_model
    from geosigns.detect.forest import ForestConfig
    from geosigns.detect.model import ScaleConfig
    from geosigns.train.detector import TrainConfig, TrainingData
    from geosigns.train.gate import GateTrainConfig
    from geosigns.train.recipe import RecipeConfig, train_from_files

    if crop_dir is None and box_csv is None:
        raise click.UsageError("give labelled examples: a crop folder (--examples) and/or a box CSV --boxes")
    _validation_apart(box_csv, validation_csv)
    if out_path.exists() and not force:
        raise OutputExistsError(f"{out_path} exists; pass --force to overwrite it")
    config = RecipeConfig(
        train=TrainConfig(
            forest=ForestConfig(
                n_trees=trees, class_weight="balanced_subsample" if balanced else None, seed=seed
            ),
            augment_copies=augment,
            colour_cells=colour_cells,
            seed=seed,
            scales=ScaleConfig(first_scale=first_scale, n_scales=n_scales, factor=scale_factor),
        ),
        combine=combine,
        mine_rounds=mine_rounds,
        mine_per_round=mine_max,
        holdout_fraction=holdout,
        shrink_boxes=shrink_boxes,
        t_c_beta=t_c_beta,
        gate=GateTrainConfig(epochs=gate_epochs, seed=seed) if gate else None,
    )
    data = TrainingData(
        crop_dir,
        box_csv,
        image_root,
        background_dir,
        n_background,
        validation_csv=validation_csv,
        validation_root=validation_root,
        mine_frames=mine_frames,
    )
    command = "geosigns " + shlex.join(sys.argv[1:])
    model = train_from_files(data, config, catalogue_path, features_path, {"command": command})
    target = save_model(model, out_path)
    counts = model.provenance["train_counts"]
    recipe = model.provenance["recipe"]
    click.echo(
        f"wrote {target}: {len(model.sign_columns)} sign classes, "
        + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    )
    click.echo(
        f"head {model.combine} (mAP on {recipe['tuned_on']}: "
        + ", ".join(f"{k} {v:.3f}" if v is not None else f"{k} -" for k, v in recipe["combine_map"].items())
        + "); t_c "
        + ", ".join(f"{c} {t:.3f}" for c, t in model.thresholds.items())
    )


@train.command("finetune")
@click.option(
    "--boxes",
    "box_csv",
    required=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="CSV image,x1,y1,x2,y2,class of EVERY sign in the training frames (other signs under their "
    "own code or 'other'; a row with only 'image' is a frame without signs).",
)
@images_opt
@click.option(
    "--validation",
    "validation_csv",
    required=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Validation frames, a CSV like --boxes, never trained on: t_c per class by best F-beta "
    "(--t-c-beta).",
)
@validation_images_opt
@click.option(
    "--backgrounds",
    "background_dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Street images without signs: more background windows and mining frames.",
)
@click.option(
    "--gtsrb",
    "gtsrb_root",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="GTSRB folder (Train.csv ...): a quarter of each batch keeps CNN^F a GTSRB classifier.",
)
@catalogue_opt
@features_opt
@click.option(
    "--base-model",
    "base_path",
    type=click.Path(exists=True, path_type=Path),
    help="Model whose pyramid and window gate the new one keeps (default: the shipped one).",
)
@click.option("--epochs", type=click.IntRange(min=1), default=6, show_default=True)
@click.option("--per-box", type=click.IntRange(min=1), default=3, show_default=True, help="Windows per sign.")
@click.option(
    "--mine-frames",
    type=click.IntRange(min=0),
    default=40,
    show_default=True,
    help="Frames (of --boxes and --backgrounds) whose false boxes become background for a second round.",
)
@click.option("--mine-max", type=click.IntRange(min=1), default=4000, show_default=True)
@click.option("--mine-epochs", type=click.IntRange(min=1), default=2, show_default=True)
@click.option(
    "--continue-from",
    "start_path",
    type=click.Path(exists=True, path_type=Path),
    help="A model this command built from the same files: skip its first round, mine once more with it "
    "(--mine-frames) and train --mine-epochs further; its rounds stay in the new model's record.",
)
@false_box_budget_opt
@t_c_shrink_opt
@t_c_beta_opt(2.0)  # geosigns.train.finetune.FinetuneRecipe.t_c_beta
@click.option(
    "--part-bonus",
    type=click.Choice(["off", "on", "auto"]),
    default="off",
    show_default=True,
    help="The paper's parts bonus (a sign's score lifted by its parts' boxes): auto chooses it by "
    "validation mAP. Off by default: chosen by validation mAP, it mapped composite signs on their parts' "
    "posts.",
)
@seed_opt
@model_output_opt
@force_opt
@fail_cleanly
def train_finetune_command(
    box_csv: Path,
    image_root: Path | None,
    validation_csv: Path,
    validation_root: Path | None,
    background_dir: Path | None,
    gtsrb_root: Path | None,
    catalogue_path: Path | None,
    features_path: Path | None,
    base_path: Path | None,
    epochs: int,
    per_box: int,
    mine_frames: int,
    mine_max: int,
    mine_epochs: int,
    start_path: Path | None,
    false_box_budget: float,
    shrink_boxes: float,
    t_c_beta: float,
    part_bonus: str,
    seed: int,
    out_path: Path,
    force: bool,
) -> None:
    """Train CNN^F and a linear head together on windows of many boxed frames (rendered or real), mine
    hard negatives, train further, tune t_c on validation frames: the recipe of the shipped model."""
    from geosigns.detect import load_model, save_model
    from geosigns.train.finetune import FinetuneConfig, FinetuneFiles, FinetuneRecipe, finetune_from_files

    _validation_apart(box_csv, validation_csv)
    if out_path.exists() and not force:
        raise OutputExistsError(f"{out_path} exists; pass --force to overwrite it")
    files = FinetuneFiles(
        box_csv,
        validation_csv,
        image_root,
        validation_root,
        background_dir,
        gtsrb_root,
        per_box=per_box,
        mine_frames=mine_frames,
    )
    recipe = FinetuneRecipe(
        finetune=FinetuneConfig(epochs=epochs, seed=seed),
        mine_limit=mine_max,
        mine_epochs=mine_epochs,
        false_box_budget=false_box_budget,
        shrink_boxes=shrink_boxes,
        t_c_beta=t_c_beta,
        part_bonus=part_bonus,
    )
    command = "geosigns " + shlex.join(sys.argv[1:])
    base = load_model(base_path)
    start = None if start_path is None else load_model(start_path)
    model = finetune_from_files(
        files, recipe, base, catalogue_path, features_path, {"command": command}, start
    )
    target = save_model(model, out_path)
    record = model.provenance["finetune"]
    click.echo(
        f"wrote {target}: {len(model.sign_columns)} sign classes, "
        + ", ".join(f"{k} {v}" for k, v in sorted(model.provenance["train_counts"].items()))
        + f"; {record['mined']} hard negatives"
    )
    click.echo(
        f"validation mAP {model.provenance['metrics']['validation']['map']:.3f}; t_c "
        + ", ".join(f"{c} {t:.3f}" for c, t in model.thresholds.items())
    )


@train.command("box-regression")
@click.option(
    "--boxes",
    "box_csv",
    required=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="CSV image,x1,y1,x2,y2,class (as for train finetune) of signs with exact, tight boxes, e.g. "
    "rendered ones; boxes under 12 px are left out.",
)
@images_opt
@model_opt
@click.option(
    "--per-box", type=click.IntRange(min=1), default=12, show_default=True, help="Windows per sign."
)
@click.option(
    "--validation",
    "validation_csv",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Validation frames (a CSV like --boxes, never trained on): t_c re-tuned on the boxes the "
    "regression moves, by the rule below (without it t_c stay as tuned on the boxes before).",
)
@validation_images_opt
@false_box_budget_opt
@t_c_shrink_opt
@t_c_beta_opt(2.0)  # as train finetune
@seed_opt
@model_output_opt
@force_opt
@fail_cleanly
def train_box_regression_command(
    box_csv: Path,
    image_root: Path | None,
    model_path: Path | None,
    per_box: int,
    validation_csv: Path | None,
    validation_root: Path | None,
    false_box_budget: float,
    shrink_boxes: float,
    t_c_beta: float,
    seed: int,
    out_path: Path,
    force: bool,
) -> None:
    """Fit a model's box regression: each final box moved onto its sign (sizes are distances), learnt
    from jittered windows of the boxes in --boxes; the network and its scores stay as they are, t_c
    too unless --validation re-tunes them on the moved boxes."""
    from geosigns.detect import load_model, save_model
    from geosigns.evaluate.labelled import read_labelled_csv
    from geosigns.train.box_regression import add_box_regression, retune_thresholds

    _validation_apart(box_csv, validation_csv)
    if out_path.exists() and not force:
        raise OutputExistsError(f"{out_path} exists; pass --force to overwrite it")
    model = load_model(model_path)
    frames = read_labelled_csv(box_csv, image_root=image_root)
    validation = None
    if validation_csv is not None:
        validation = read_labelled_csv(
            validation_csv, model.catalogue.codes, validation_root, check_boxes=True
        )
    command = "geosigns " + shlex.join(sys.argv[1:])
    model = add_box_regression(model, frames, per_box, seed, {"command": command, "boxes": str(box_csv)})
    if validation is not None:
        rule = {"false_box_budget": false_box_budget, "shrink_boxes": shrink_boxes, "t_c_beta": t_c_beta}
        model = retune_thresholds(model, validation, str(validation_csv), **rule)
    else:
        log.warning(
            "t_c stay as tuned on the boxes before this regression; pass --validation to re-tune them on "
            "the boxes it moves"
        )
    target = save_model(model, out_path)
    record = model.provenance["box_regression"]
    before, after = record["held_out_sd_before"][0], record["held_out_sd_after"][0]
    click.echo(
        f"wrote {target}: {record['examples']} windows of {record['frames']} frames; held-out size error "
        f"{100 * before:.1f} % -> {100 * after:.1f} %"
        + ("; t_c " + ", ".join(f"{c} {t:.3f}" for c, t in model.thresholds.items()) if validation else "")
    )


@cli.command("detect")
@click.argument(
    "images", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path)
)
@model_opt
@click.option("--format", "fmt", type=click.Choice(["csv", "json"]), default="csv", show_default=True)
@click.option(
    "--all-candidates",
    is_flag=True,
    help="Every box down to t_min after NMS, not only those above each class's threshold t_c "
    "(for precision-recall curves).",
)
@click.option(
    "--t-min",
    type=option_type(DetectConfig, "t_min"),
    default=None,
    help="Lowest window score that becomes a candidate box (default: the detect config's, 0.2).",
)
@click.option(
    "--exact",
    is_flag=True,
    help="Score every window, not only those the model's window gate passes (slower; same boxes for a "
    "model without a gate).",
)
@device_opt
@fail_cleanly
def detect_command(
    images: tuple[Path, ...],
    model_path: Path | None,
    fmt: str,
    all_candidates: bool,
    t_min: float | None,
    exact: bool,
    device: str,
) -> None:
    """Detect signs in images: one row per box (file,class,score,x1,y1,x2,y2; original pixels)."""
    from geosigns.detect import detect_images, load_model

    cfg = DetectConfig(gate=not exact) if t_min is None else DetectConfig(t_min=t_min, gate=not exact)
    model = load_model(model_path, device=device)
    frame = detect_images(model, images, cfg, apply_thresholds=not all_candidates)  # warns per skipped image
    if len(frame.attrs.get("skipped", [])) == len(images):
        raise GeosignsError(
            f"none of the {len(images)} image(s) could be read (first: {images[0]}); "
            "pass JPEG, PNG or PPM files"
        )
    if fmt == "json":
        click.echo(json.dumps(frame.to_dict(orient="records"), indent=2))  # paths without escaped /s
    else:
        click.echo(frame.to_csv(index=False, float_format="%.4g"), nl=False)


# localize: localize ---------------------------------------------------------------------------------


@cli.command("localize")
@tour_dir_arg
@click.option(
    "--detections",
    "detections_csv",
    required=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Detections CSV as `geosigns detect --format csv` prints it (file,class,score,x1,y1,x2,y2).",
)
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--catalogue",
    "catalogue_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Sign catalogue TOML the classes come from (default: the built-in German one).",
)
@force_opt
@fail_cleanly
def localize_command(
    tour_dir: Path, detections_csv: Path, out_dir: Path, catalogue_path: Path | None, force: bool
) -> None:
    """Map detections: OUT/observations.geojson (single views) and OUT/signs.geojson (fused signs).

    Like `process`, a rerun with the same inputs reuses the results; other inputs need --force.
    """
    from geosigns.pipeline import localize_tour

    reports = localize_tour(tour_dir, detections_csv, out_dir, catalogue_path=catalogue_path, force=force)
    read, mapped = reports["detect"], reports["localize"]
    if read.get("skipped_detections"):
        click.echo(
            f"skipped {read['skipped_detections']} detection(s) of file(s) not in the tour: "
            + ", ".join(read["skipped_files"]),
            err=True,
        )
    how = " (reused)" if mapped["reused"] else ""
    click.echo(
        f"{out_dir}: {mapped['observations']} observations from {mapped['detections']} detections, "
        f"{mapped['signs']} signs{how}"
    )


# localize: simulate ---------------------------------------------------------------------------------


def _image_size(ctx: click.Context, param: click.Parameter, value: str) -> tuple[int, int]:
    width, _, height = value.lower().partition("x")
    if not (width.isascii() and width.isdigit() and height.isascii() and height.isdigit()) or not (
        16 <= int(width) <= 8192 and 16 <= int(height) <= 8192
    ):
        raise click.BadParameter(f"{value!r}: write WIDTHxHEIGHT in pixels, 16x16 to 8192x8192, e.g. 960x540")
    return int(width), int(height)


def _sign_sizes(ctx: click.Context, param: click.Parameter, value: str) -> tuple[float, ...]:
    try:
        sizes = tuple(float(v) for v in value.split(","))
    except ValueError:
        sizes = ()
    if not sizes or not all(0.1 <= size <= 10 for size in sizes):  # NaN and inf fail too
        raise click.BadParameter(
            f"{value!r}: write factors of the catalogue's size (0.1 to 10) separated by commas, e.g. "
            "0.7,1,1.25"
        )
    return sizes


@cli.command()
@click.option(
    "-o",
    "--output",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Tour folder to write (must be empty or absent unless --force).",
)
@click.option("--synthetic", is_flag=True, help="A synthetic route (the default when no --ride is given).")
@click.option(
    "--ride",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Follow the smoothed GPS track of a real SimRa ride file instead.",
)
@click.option("--ride-start-s", type=FiniteFloatRange(min=0), default=0.0, show_default=True)
@click.option(
    "--mapillary",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Take the signs from this Mapillary GeoJSON layout near the route instead of placing them.",
)
@catalogue_opt
@click.option(
    "--seed",
    type=click.IntRange(0, 2**32 - 1),
    default=0,
    show_default=True,
    help="Route, signs and scenery (and noise).",
)
@click.option(
    "--noise-seed",
    type=click.IntRange(min=0),
    default=None,
    help="Another pass over the same route and signs: fresh GPS, sensor and image noise.",
)
@click.option("--frames", "n_frames", type=click.IntRange(1, 100_000), default=60, show_default=True)
@click.option("--hfov-deg", type=FiniteFloatRange(1, 170), default=60.0, show_default=True)
@click.option(
    "--pitch-deg",
    type=FiniteFloatRange(-45, 45, min_open=True, max_open=True),
    default=0.0,
    show_default=True,
    help="The camera tilted up (negative: down); localize measures it from the signs' boxes.",
)
@click.option(
    "--image-size", default="960x540", show_default=True, callback=_image_size, help="WIDTHxHEIGHT."
)
@click.option(
    "--gps-sigma-m", type=FiniteFloatRange(0, 1000), default=3.0, show_default=True, help="RMS error."
)
@click.option("--gps-tau-s", type=FiniteFloatRange(min=0, min_open=True), default=30.0, show_default=True)
@click.option(
    "--gps-burst-rate",
    type=FiniteFloatRange(0, 1),
    default=0.0,
    show_default=True,
    help="Multipath bursts: the share of fixes from which 8 s of fixes sit 15 m off (ingest shifts them "
    "back).",
)
@click.option(
    "--sign-sizes",
    default="1",
    show_default=True,
    callback=_sign_sizes,
    help="Each post's size on the catalogue's, drawn per post from these factors, e.g. 0.7,1,1,1,1.25 "
    "(VwV-StVO size classes 1-3 at 1:3:1).",
)
@click.option(
    "--backdrops",
    "backdrop_dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="A folder of street photos (JPEG/PNG) to stand the posts in front of, one per frame, instead of "
    "the drawn scenery; they must show none of the catalogue's signs.",
)
@click.option("--no-images", is_flag=True, help="Write 1x1 placeholder JPEGs (fast; truth unchanged).")
@force_opt
@fail_cleanly
def simulate(
    out_dir: Path,
    synthetic: bool,
    ride: Path | None,
    ride_start_s: float,
    mapillary: Path | None,
    catalogue_path: Path | None,
    seed: int,
    noise_seed: int | None,
    n_frames: int,
    hfov_deg: float,
    pitch_deg: float,
    image_size: tuple[int, int],
    gps_sigma_m: float,
    gps_tau_s: float,
    gps_burst_rate: float,
    sign_sizes: tuple[float, ...],
    backdrop_dir: Path | None,
    no_images: bool,
    force: bool,
) -> None:
    """Write a simulated tour with its ground truth (sign positions, true boxes, true track).

    The signs are those of the catalogue (--catalogue: another country's works as it is).
    """
    from geosigns.simulate import SimulationConfig, simulate_tour

    if synthetic and ride is not None:
        raise click.UsageError("--synthetic and --ride exclude each other")
    backdrops: tuple[Path, ...] = ()
    if backdrop_dir is not None:
        backdrops = tuple(
            sorted(p for p in backdrop_dir.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
        )
        if not backdrops:
            raise click.BadParameter(f"{backdrop_dir} holds no .jpg or .png photo", param_hint="--backdrops")
    cfg = SimulationConfig(
        seed=seed,
        noise_seed=noise_seed,
        n_frames=n_frames,
        ride=ride,
        ride_start_s=ride_start_s,
        mapillary=mapillary,
        catalogue=catalogue_path,
        hfov_deg=hfov_deg,
        camera_pitch_deg=pitch_deg,
        image_width_px=image_size[0],
        image_height_px=image_size[1],
        gps_sigma_m=gps_sigma_m,
        gps_tau_s=gps_tau_s,
        gps_burst_rate=gps_burst_rate,
        sign_sizes=sign_sizes,
        backdrops=backdrops,
        render=not no_images,
    )
    result = simulate_tour(out_dir, cfg, force=force)
    click.echo(
        f"{out_dir}: {result.n_frames} frames, {result.n_signs} signs on {result.n_posts} posts, "
        f"{result.n_truth_boxes} true boxes, GPS RMS error "
        + (
            f"{result.gps_rms_error_m:.1f} m"
            if math.isfinite(result.gps_rms_error_m)
            else "n/a (every fix an outlier)"
        )
        + f" ({result.n_gps_outliers} outlier fixes left out)"
    )


# pipeline: process ----------------------------------------------------------------------------------


EXIT_SOME_TOURS_FAILED = 3


@cli.command(
    "process",
    epilog="Exit codes: 0 done; 1 error (with several tours: every tour failed); 2 usage "
    "error; 3 some tours failed and were skipped, the others were processed and fused.",
)
@click.argument(
    "tour_dirs", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False, path_type=Path)
)
@click.option(
    "-o",
    "--output",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Output folder (several tours: one sub-folder each, plus the signs of all tours fused).",
)
@model_opt
@force_opt
@click.option(
    "--workers",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Detect on a local dask cluster of N worker processes (0: in this process).",
)
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    default=None,
    help="Detect on the workers of this running dask scheduler, e.g. tcp://host:8786 (they need geosigns "
    "installed, not the tours or the model file).",
)
@click.option("--frames", "mode", type=option_type(FilterConfig, "mode"), default=None, help=FRAMES_HELP)
@device_opt
@format_opt
@fail_cleanly
def process_command(
    tour_dirs: tuple[Path, ...],
    out_dir: Path,
    model_path: Path | None,
    force: bool,
    workers: int,
    scheduler: str | None,
    mode: str | None,
    device: str,
    fmt: str,
) -> None:
    """Detect and map the signs of one or more tours: GeoJSON, GeoPackage, JOSM .osm, Rerun .rrd.

    A rerun reuses every stage whose inputs are unchanged (an interrupted detection resumes where it
    stopped); results made from other inputs are never overwritten without --force. Of several tours, one
    that fails is skipped and named; the others go on, and their signs are fused with the [localize]
    settings their tour.toml files share (where they differ, the run's, with a warning).
    """
    from geosigns.pipeline import ToursFailedError, process

    if workers and scheduler:
        raise click.UsageError("--workers and --scheduler exclude each other: pass one of them")
    try:
        result = process(
            list(tour_dirs),
            out_dir,
            model_path=model_path,
            force=force,
            workers=workers,
            scheduler=scheduler,
            device=device,
            progress=log.isEnabledFor(logging.WARNING),
            overrides={"filter": {"mode": mode}} if mode else None,
        )
    except ToursFailedError as exc:
        for name, message in exc.failed.items():
            click.echo(f"Error: tour {name}: {_one_line(message)}", err=True)
        sys.exit(1)
    click.echo(json.dumps(result.to_json(), indent=2) if fmt == "json" else result.summary())
    for name, message in result.failed.items():
        click.echo(f"Error: tour {name}: {_one_line(message)}", err=True)
    if result.failed:
        sys.exit(EXIT_SOME_TOURS_FAILED)


# compare: what OSM is missing ----------------------------------------------------------------------


@cli.command("compare")
@click.argument("out_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "--osm",
    "extract",
    required=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="OSM extract (.osm or .osm.pbf) of the tour's region; a city or Land extract is fine.",
)
@click.option(
    "-o",
    "--output",
    "review_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Folder for review.geojson, review.gpkg and new-signs.osm (default: OUT_DIR).",
)
@catalogue_opt
@click.option(
    "--no-same", is_flag=True, help="Leave signs already in OSM out of the files (e.g. for MapRoulette)."
)
@force_opt
@format_opt
@fail_cleanly
def compare_command(
    out_dir: Path,
    extract: Path,
    review_dir: Path | None,
    catalogue_path: Path | None,
    no_same: bool,
    force: bool,
    fmt: str,
) -> None:
    """What OSM is missing: new and changed signs, and the tags the signs imply for their ways.

    OUT_DIR is a `geosigns process` output folder. Check every finding on the photos before editing OSM.
    """
    from geosigns.compare import compare_outputs

    result = compare_outputs(
        out_dir, extract, review_dir, catalogue_path=catalogue_path, force=force, include_same=not no_same
    )
    click.echo(json.dumps(result.to_json(), indent=2) if fmt == "json" else result.summary())


def main() -> None:
    cli()
