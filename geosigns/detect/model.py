"""The detector model file: feature weights, forest arrays, head, catalogue, scales, thresholds, provenance.

Mappers share models for new classes, so reading one must never run code: a model is a single safetensors
file (plain tensors) whose header carries one JSON document with everything else. A model *folder* holds
that file as ``detector.safetensors`` plus ``detector.json``, a readable copy of the JSON for reviewers
(never read back).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict, dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geosigns.atomic import atomic_folder
from geosigns.catalogue import Catalogue
from geosigns.detect.fcn import COMBINE_MODES, DetectorNet, LinearHead, feature_dim
from geosigns.detect.features import (
    FeatureNet,
    FeatureNetInfo,
    output_size,
    read_safetensors,
    write_safetensors,
)
from geosigns.detect.forest import ForestArrays
from geosigns.detect.gate import WindowGate
from geosigns.detect.memory import keep_freed_memory
from geosigns.detect.refine import BoxRegressor
from geosigns.errors import GeosignsError, ModelFileError
from geosigns.provenance import finite

log = logging.getLogger(__name__)

FORMAT_NAME = "geosigns-detector"
FORMAT_VERSION = 1
MODEL_FILE = "detector.safetensors"
README_FILE = "detector.json"
BACKGROUND = "background"
OTHER = "other"
"""Output classes that are not signs: background, and signs outside the catalogue ("other sign")."""
NON_SIGN = (BACKGROUND, OTHER)


@dataclass(frozen=True)
class ScaleConfig:
    """The image pyramid the model was tuned for: s_k = first_scale / factor**k, k < n_scales."""

    first_scale: float = 1.0
    n_scales: int = 8
    factor: float = 1.3
    max_width_px: int | None = None
    """Images wider than this start the pyramid lower, at first_scale × max_width_px / width: the
    smallest box then covers the same share of the view, so a wide frame is not searched for signs
    farther away than a narrow one (a 15 px box in a 60° full-HD frame is a sign 66 m off, beyond
    ``[localize] max_distance_m``; upscaled 1.6×, such frames gave most false boxes). None: the same
    pyramid for every size (model files before it)."""

    def __post_init__(self) -> None:
        width = self.max_width_px
        if width is not None and (isinstance(width, bool) or not isinstance(width, int) or width <= 0):
            raise ValueError(f"scales.max_width_px must be a positive number of pixels, not {width!r}")
        # a pyramid that grows, or one of many 4x-upscaled levels, asks for more memory than any machine has
        for name, value, low, high in (
            ("first_scale", self.first_scale, 0.0, 4.0),
            ("factor", self.factor, 1.0, 4.0),
            ("n_scales", self.n_scales, 0, 32),
        ):
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not number or not low < value <= high or (name == "n_scales" and not isinstance(value, int)):
                raise ValueError(f"scales.{name} must be a number in ({low:g}, {high:g}], not {value!r}")


@dataclass(frozen=True)
class DetectorModel:
    """Everything needed to detect signs; ``classes`` are the output columns (codes, background, other)."""

    feature_net: FeatureNet
    feature_info: FeatureNetInfo
    classes: tuple[str, ...]
    catalogue: Catalogue
    forest: ForestArrays | None
    head: LinearHead | None = None
    combine: str = "forest"
    scales: ScaleConfig = field(default_factory=ScaleConfig)
    thresholds: dict[str, float] = field(default_factory=dict)
    class_nms_iou: float = 0.5
    nms_iou: float = 0.5
    """The global NMS overlap (the paper's 0.5 unless tuned on validation); ``[detect] nms_iou`` overrides."""
    part_bonus: bool = True
    """Whether a box gains the paper's parts bonus (:func:`geosigns.detect.boxes.add_part_bonus`); on as in
    the paper unless validation chose otherwise (a softmax head's scores near 1 let the bonus lift a
    composite sign's box over its part's)."""
    part_suppression: bool = False
    """Whether a part's box inside its sign's box goes (:func:`geosigns.detect.boxes.suppress_parts`); not
    in the paper, so off unless validation chose it."""
    box_voting: bool = False
    """Whether each kept box is refined by the candidates overlapping it
    (:func:`geosigns.detect.boxes.vote_boxes`); not in the paper, so off unless validation chose it."""
    box_aspect: bool = False
    """Whether a box takes its sign's width / height from the catalogue
    (:func:`geosigns.detect.boxes.shape_boxes`); off unless validation chose it."""
    box_scales: dict[str, float] = field(default_factory=dict)
    """Each class's boxes are scaled about their centre by this (missing: 1): the median true / detected
    side on validation."""

    @property
    def box_aspects(self) -> dict[str, float]:
        """Width / height of each class's sign where not square, when ``box_aspect`` is on."""
        if not self.box_aspect:
            return {}
        return {s.code: s.aspect for s in self.catalogue.signs if s.width_mm != s.height_mm}

    provenance: dict[str, Any] = field(default_factory=dict)
    colour_cells: bool = False
    """Whether the colour-layout features (:mod:`geosigns.detect.colour`) follow relu3 in the input."""
    gate: WindowGate | None = None
    """The cascade's first stage (:mod:`geosigns.detect.gate`); None: every window is scored."""
    box_regressor: BoxRegressor | None = None
    """Moves each final box onto its sign (:mod:`geosigns.detect.refine`); None: the rules' boxes."""
    device: str = "cpu"
    """Where the network runs (a torch device name); not part of the file."""

    @cached_property
    def net(self) -> DetectorNet:
        keep_freed_memory()  # the network is about to allocate per-scale maps over and over
        background = self.classes.index(BACKGROUND) if BACKGROUND in self.classes else 0
        net = DetectorNet(
            self.feature_net, self.forest, self.head, self.combine, self.colour_cells, self.gate, background
        )
        return net.eval().to(self.device)

    @property
    def feature_dim(self) -> int:
        """Length of the feature vector the forest and head read."""
        return feature_dim(self.colour_cells)

    @property
    def sign_columns(self) -> dict[int, str]:
        """Map output channel → catalogue code for the sign classes (background/other excluded)."""
        return {i: code for i, code in enumerate(self.classes) if code not in NON_SIGN}

    def with_net(self, **changes: Any) -> DetectorModel:
        """A copy with some fields replaced (the cached network is rebuilt)."""
        values = {f: getattr(self, f) for f in self.__dataclass_fields__}
        values.update(changes)
        return DetectorModel(**values)


def _resolve(path: Path) -> Path:
    return path / MODEL_FILE if path.is_dir() else path


def save_model(model: DetectorModel, path: Path) -> Path:
    """Write a model to ``path`` (a ``.safetensors`` file, or a folder); returns the safetensors file."""
    folder_form = path.suffix != ".safetensors"
    target = path / MODEL_FILE if folder_form else path
    tensors: dict[str, torch.Tensor] = {
        f"features.{name}": t.detach().cpu().contiguous()
        for name, t in model.feature_net.state_dict().items()
    }
    if model.forest is not None:
        for name, array in model.forest.to_arrays().items():
            tensors[f"forest.{name}"] = torch.from_numpy(np.ascontiguousarray(array))
    if model.gate is not None:
        tensors.update(model.gate.to_tensors())
    if model.box_regressor is not None:
        tensors["box_regression.weight"] = torch.from_numpy(
            np.ascontiguousarray(model.box_regressor.weight, dtype=np.float32)
        )
        tensors["box_regression.bias"] = torch.from_numpy(
            np.ascontiguousarray(model.box_regressor.bias, dtype=np.float32)
        )
    if model.head is not None:
        tensors["head.weight"] = torch.from_numpy(np.ascontiguousarray(model.head.weight, dtype=np.float32))
        tensors["head.bias"] = torch.from_numpy(np.ascontiguousarray(model.head.bias, dtype=np.float32))
    document = {
        "classes": list(model.classes),
        "catalogue": model.catalogue.to_records(),
        "feature_info": finite(asdict(model.feature_info)),
        "combine": model.combine,
        "scales": asdict(model.scales),
        "thresholds": model.thresholds,
        "class_nms_iou": model.class_nms_iou,
        "nms_iou": model.nms_iou,
        "part_bonus": model.part_bonus,
        "part_suppression": model.part_suppression,
        "box_voting": model.box_voting,
        "box_aspect": model.box_aspect,
        "box_scales": model.box_scales,
        "colour_cells": model.colour_cells,
        "gate": None if model.gate is None else model.gate.to_document(),
        "box_regression": None
        if model.box_regressor is None
        else {"canvas_px": model.box_regressor.canvas_px},
        "provenance": finite(model.provenance),  # records: NaN would make the README non-JSON
    }
    text = json.dumps(document, sort_keys=True, default=_json_default)
    header = {"format": FORMAT_NAME, "format_version": str(FORMAT_VERSION), "model": text}
    if not folder_form:
        write_safetensors(target, tensors, header)
    else:  # tensors and README move in together: never one without the other, nor the last model's
        readme = json.loads(text)
        readme["tensors"] = {name: list(t.shape) for name, t in sorted(tensors.items())}
        with atomic_folder(path) as scratch:
            try:
                write_safetensors(scratch / MODEL_FILE, tensors, header)
            except OSError as exc:  # named as the user knows it, not by the scratch folder
                raise OSError(exc.errno, exc.strerror, str(target)) from exc
            (scratch / README_FILE).write_text(
                json.dumps(readme, indent=2, sort_keys=True) + "\n", encoding="utf-8"
            )
    log.info("wrote detector model %s (%d tensors)", target, len(tensors))
    return target


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot store {type(value).__name__} in a model file")


def default_model_path() -> Path:
    """The detector shipped inside the package (cyclist signs)."""
    return Path(str(resources.files("geosigns") / "data" / "models" / MODEL_FILE))


def load_model(path: Path | None = None, device: str = "cpu") -> DetectorModel:
    """Read a detector model (file or folder; None: the shipped default). Never executes code.

    ``device`` is ``auto``, ``cpu`` or ``cuda`` (:func:`geosigns.detect.device.resolve_device`)."""
    from geosigns.detect.device import resolve_device

    torch_device = str(resolve_device(device))
    path = default_model_path() if path is None else Path(path)
    target = _resolve(path)
    if not target.is_file():
        raise ModelFileError(
            f"detector model {path} does not exist; train one with `geosigns train forest` or omit --model"
        )
    header, tensors = read_safetensors(
        target,
        lambda exc: (
            f"{target} is not a geosigns detector model (not a safetensors file: {exc}); "
            "pass a model written by `geosigns train forest`"
        ),
    )
    if header.get("format") != FORMAT_NAME:
        raise ModelFileError(
            f"{target} is a safetensors file but not a geosigns detector model "
            f"(format {header.get('format')!r}); pass a model written by `geosigns train forest`"
        )
    if header.get("format_version") != str(FORMAT_VERSION):
        raise ModelFileError(
            f"{target} has detector format version {header.get('format_version')}; this geosigns reads "
            f"{FORMAT_VERSION}: retrain it with `geosigns train forest`"
        )
    # it would load, and find nothing (NaN scores pass no threshold); inf is sound (a forest's open splits)
    broken = [name for name, t in tensors.items() if t.is_floating_point() and bool(torch.isnan(t).any())]
    if broken:
        raise ModelFileError(
            f"{target} is a damaged geosigns detector model (weights {', '.join(sorted(broken)[:3])} hold "
            "NaN); retrain it"
        )
    try:
        model = _from_parts(json.loads(header["model"]), tensors)
        _ = model.net  # built here, on the CPU: a head or forest its combine needs, tensors that do not fit
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, GeosignsError) as exc:
        raise ModelFileError(f"{target} is a damaged geosigns detector model ({exc}); retrain it") from exc
    untuned = [c for c in model.classes if c not in NON_SIGN and c not in model.thresholds]
    if untuned:  # thresholds.get(code, inf): such a class is never detected
        log.warning(
            "%s has no threshold t_c for %s: its final boxes leave them out (--all-candidates shows them)",
            target,
            ", ".join(untuned),
        )
    if torch_device == "cpu":
        return model
    try:  # the file is sound: what fails now is the device (out of memory, a GPU that went away)
        model = model.with_net(device=torch_device)
        _ = model.net
    except RuntimeError as exc:
        raise GeosignsError(
            f"cannot put the detector on {torch_device} ({str(exc).splitlines()[0]}); free the GPU or "
            "pass --device cpu"
        ) from exc
    return model


def _box_scales(value: Any) -> dict[str, float]:
    if not isinstance(value, dict):
        raise ValueError(f"box_scales must map classes to factors, not {value!r}")
    out = {}
    for code, factor in value.items():
        number = _number(factor)
        if number is None or not 0.5 <= number <= 2.0:
            raise ValueError(f"box_scales[{code!r}] must be a number between 0.5 and 2, not {factor!r}")
        out[str(code)] = number
    return out


def _number(value: Any) -> float | None:
    """``value`` as a finite float, or None where it is no number (a bool, a string, NaN, inf)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def _overlap(name: str, value: Any) -> float:
    """An NMS overlap: beyond (0, 1] it keeps every duplicate or suppresses every neighbour."""
    number = _number(value)
    if number is None or not 0.0 < number <= 1.0:
        raise ValueError(f"{name} must be an overlap in (0, 1], not {value!r}")
    return number


def _thresholds(value: Any, classes: tuple[str, ...]) -> dict[str, float]:
    """t_c per class: a NaN would detect nothing of its class without a word; a class the model lacks
    means a file put together from two models."""
    if not isinstance(value, dict):
        raise ValueError(f"thresholds must map classes to scores, not {value!r}")
    out = {}
    for code, t in value.items():
        number = math.inf if t == math.inf else _number(t)  # inf: the class switched off
        if number is None or number < 0.0:
            raise ValueError(f"thresholds[{code!r}] must be a score >= 0 (inf: never), not {t!r}")
        if code not in classes:
            raise ValueError(f"thresholds name {code!r}, which is not one of the model's classes")
        out[str(code)] = number
    return out


def _from_parts(doc: dict[str, Any], tensors: dict[str, torch.Tensor]) -> DetectorModel:
    info_raw = doc["feature_info"]
    info = FeatureNetInfo(
        class_ids=tuple(int(c) for c in info_raw["class_ids"]), metadata=info_raw["metadata"]
    )
    feature_net = FeatureNet(n_classes=len(info.class_ids))
    prefix = "features."
    feature_net.load_state_dict(
        {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}, strict=True
    )
    feature_net.eval()
    forest_arrays = {k[len("forest.") :]: v.numpy() for k, v in tensors.items() if k.startswith("forest.")}
    forest = ForestArrays.from_arrays(forest_arrays) if forest_arrays else None
    head = None
    if "head.weight" in tensors:
        head = LinearHead(tensors["head.weight"].numpy(), tensors["head.bias"].numpy())
    classes = tuple(str(c) for c in doc["classes"])
    catalogue = Catalogue.from_records(doc["catalogue"], source="model catalogue")
    missing = [c for c in classes if c not in NON_SIGN and c not in catalogue]
    if missing:
        raise ValueError(f"classes {missing} are not in the model's catalogue")
    n_out = {len(classes)}
    if forest is not None:
        n_out.add(forest.n_classes)
    if head is not None:
        n_out.add(len(head.bias))
    if len(n_out) != 1:
        raise ValueError("forest, head and class list disagree on the number of classes")
    combine = str(doc["combine"])
    if combine not in COMBINE_MODES:
        raise ValueError(f"unknown combine mode {combine!r}")
    colour_cells = bool(doc.get("colour_cells", False))  # files before colour features lack the key
    dim = feature_dim(colour_cells)
    if forest is not None and forest.n_features != dim:
        raise ValueError(f"the forest reads {forest.n_features} features, the feature layers give {dim}")
    if head is not None and head.weight.shape[1] != dim:
        raise ValueError(f"the head reads {head.weight.shape[1]} features, the feature layers give {dim}")
    gate = WindowGate.from_parts(doc["gate"], tensors) if doc.get("gate") else None  # older files: none
    regressor = None
    if doc.get("box_regression"):  # older files: none
        regressor = BoxRegressor(
            tensors["box_regression.weight"].numpy(),
            tensors["box_regression.bias"].numpy(),
            int(doc["box_regression"]["canvas_px"]),
        )
        expected = dim * output_size(regressor.canvas_px) ** 2
        if regressor.weight.shape[1] != expected:
            raise ValueError(
                f"the box regression reads {regressor.weight.shape[1]} features, "
                f"the feature layers give {expected}"
            )
    return DetectorModel(
        gate=gate,
        box_regressor=regressor,
        feature_net=feature_net,
        feature_info=info,
        classes=classes,
        catalogue=catalogue,
        forest=forest,
        head=head,
        combine=combine,
        scales=ScaleConfig(**doc["scales"]),
        thresholds=_thresholds(doc["thresholds"], classes),
        class_nms_iou=_overlap("class_nms_iou", doc.get("class_nms_iou", 0.5)),
        nms_iou=_overlap("nms_iou", doc.get("nms_iou", 0.5)),  # files before it was stored: the paper's 0.5
        part_bonus=bool(doc.get("part_bonus", True)),
        part_suppression=bool(doc.get("part_suppression", False)),
        box_voting=bool(doc.get("box_voting", False)),
        box_aspect=bool(doc.get("box_aspect", False)),
        box_scales=_box_scales(doc.get("box_scales", {})),
        provenance=dict(doc["provenance"]),
        colour_cells=colour_cells,
    )
