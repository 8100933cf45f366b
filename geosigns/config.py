"""Defaults for every stage, as frozen dataclasses; overlaid by ``tour.toml`` and CLI options.

Each stage reads only its own section. Unknown keys in a config file are an error (typos must not
silently fall back to defaults). Values the paper gives in garbled units are interpreted here and the
interpretation is documented next to the field.

**Every value is validated when a config is made** (construction, ``dataclasses.replace`` and
:meth:`Config.overlay` alike), so a wrong value stops the run with one line before any stage starts:
``/rides/a/tour.toml [filter] bump_k = 'high': expected a number > 0`` (:class:`ConfigError`, exit 1 on
the command line). A field's type comes from its annotation (``float`` takes any number but not
``true``; ``int`` only integers; ``bool`` only ``true``/``false``; ``X | None``: ``None`` means "not
set", which a TOML file expresses by leaving the key out) and its range or choices from
``metadata=allowed(...)`` next to it. The ranges are listed for users in docs/tour-format.md.

CLI options that set these values (``geosigns filter --min-distance-m/--min-turn-deg``, ``geosigns detect
--t-min``) take their click type from the same declaration (:func:`option_type`: a click range type with
the field's bounds), so a bad one is a click usage error (exit 2, click's message) before any config is
made. The config built from them is then validated like any other.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar, Union

from geosigns.errors import GeosignsError

if typing.TYPE_CHECKING:
    import click


class ConfigError(GeosignsError):
    """A stage setting (tour.toml ``[filter]``/``[detect]``/``[localize]``, a CLI option) is not allowed."""


# ---- the declarative part: what a field allows -----------------------------------------------------


@dataclass(frozen=True)
class Range:
    """Numbers between ``lo`` and ``hi`` (either may be absent); ``*_open`` excludes the bound itself;
    ±inf only where ``infinite`` (a setting whose inf means "no limit")."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    infinite: bool = False

    def __contains__(self, x: float) -> bool:
        if math.isnan(x) or (math.isinf(x) and not self.infinite):
            return False
        above = self.lo is None or (x > self.lo if self.lo_open else x >= self.lo)
        below = self.hi is None or (x < self.hi if self.hi_open else x <= self.hi)
        return above and below

    def text(self) -> str:
        """``> 0``, ``>= 1``, ``in (0, 1]``, or '' for every number."""
        if self.lo is not None and self.hi is not None:
            left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
            return f"in {left}{_num(self.lo)}, {_num(self.hi)}{right}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {_num(self.lo)}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {_num(self.hi)}"
        return ""


def allowed(
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: tuple[str, ...] | None = None,
    infinite: bool = False,
) -> dict[str, Any]:
    """Field metadata: the range (``gt``/``ge`` below, ``lt``/``le`` above; ±inf only if ``infinite``)
    or the choices of a string."""
    if choices is not None:
        return {"choices": choices}
    lo, hi = ge if gt is None else gt, le if lt is None else lt
    return {"range": Range(lo, hi, lo_open=gt is not None, hi_open=lt is not None, infinite=infinite)}


@dataclass(frozen=True)
class Rule:
    """What one field allows: its kind (from the annotation), whether None is allowed, range, choices."""

    kind: type  # float, int, bool or str
    optional: bool
    range: Range = Range()
    choices: tuple[str, ...] = ()

    def accepts(self, value: Any) -> bool:
        if value is None:
            return self.optional
        if self.kind is bool:
            return isinstance(value, bool)
        if self.kind is str:
            return isinstance(value, str) and (not self.choices or value in self.choices)
        # bool is an int subclass: `true` is not a number here; numpy's numbers are Real/Integral
        number = numbers.Integral if self.kind is int else numbers.Real
        return isinstance(value, number) and not isinstance(value, bool) and float(value) in self.range

    def text(self) -> str:
        """What is allowed, as the error message says it."""
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            return "one of " + ", ".join(map(repr, self.choices)) if self.choices else "text"
        kind = "an integer" if self.kind is int else "a number" if self.range.infinite else "a finite number"
        return " ".join(filter(None, [kind, self.range.text()]))


# ---- the stage tables -------------------------------------------------------------------------------


class _Validated:
    """Mixin of the stage configs: every field is checked against its :class:`Rule` on construction."""

    table: ClassVar[str]  # its name in tour.toml

    def __post_init__(self) -> None:
        for name in rules(type(self)):
            check_value(type(self), name, getattr(self, name))


FILTER_MODES = ("adaptive", "motion", "all")  # geosigns.filter.MODES


@dataclass(frozen=True)
class FilterConfig(_Validated):
    """Frame selection (paper V-B). Owned by geosigns/filter.

    The paper's bandwidths "2 km/h²", "1.5 g" and "10 g" are read as Gaussian σ in seconds; the bump
    ratio is taken over the power of the acceleration norm minus its long-term mean (see
    geosigns/filter/motion.py). The speed-drop threshold is calibrated on the real SimRa rides so that
    ``motion`` shrinks the frames about 5x, as in the paper (benchmarks/filter/reduction.md). The default
    mode, target and floor were chosen by sign recall and frames kept (benchmarks/filter/modes.md):
    ``adaptive`` at 3.5x with a frame every 15 m keeps 97.7 % of the simulated signs in a frame and
    90.3 % in two; ``motion`` 52.3 % and 38.9 %.
    """

    table: ClassVar[str] = "filter"

    # "adaptive": the cues, thresholded per tour to keep 1/target_reduction of the frames, plus a floor;
    # "motion": the cues at the fixed thresholds below (paper V-B as is); "all": every frame
    mode: str = field(default="adaptive", metadata=allowed(choices=FILTER_MODES))
    # adaptive: keep about frames / target_reduction per tour, floor included; >= 1
    target_reduction: float = field(default=3.5, metadata=allowed(ge=1))
    # adaptive floor: at most this many metres travelled between kept frames (a sign, visible over
    # ~30 m, lands in >= 2 frames); > 0 (inf or None: no floor)
    min_frames_every_m: float | None = field(default=15.0, metadata=allowed(gt=0, infinite=True))
    # ... and at most this many seconds between kept frames (unset: no time floor); > 0
    min_frames_every_s: float | None = field(default=None, metadata=allowed(gt=0, infinite=True))
    # tours of at most this many frames keep them all (every mode); >= 0
    keep_all_max_frames: int = field(default=5, metadata=allowed(ge=0))
    # σ of the derivative-of-Gaussian over GPS speed ("2 km/h²"); in [0.1, 600] (a finer σ than the
    # sensors' own spacing smooths nothing, and 1e-300 had divided by zero)
    speed_sigma_s: float = field(default=2.0, metadata=allowed(ge=0.1, le=600))
    # keep where dv/dt < -threshold; >= 0 (0: every slowing down)
    speed_drop_threshold_mps2: float = field(default=0.09, metadata=allowed(ge=0))
    bump_short_sigma_s: float = field(default=1.5, metadata=allowed(ge=0.1, le=600))  # "1.5 g"
    bump_long_sigma_s: float = field(default=10.0, metadata=allowed(ge=0.1, le=600))  # "10 g"
    bump_k: float = field(default=2.8, metadata=allowed(gt=0))  # keep where short/long > k; > 0
    # de-duplication off unless set: keep a frame only after moving this far (>= 0) ...
    dedup_min_distance_m: float | None = field(default=None, metadata=allowed(ge=0))
    # ... or turning this much (either suffices); in [0, 180]
    dedup_min_turn_deg: float | None = field(default=None, metadata=allowed(ge=0, le=180))


@dataclass(frozen=True)
class DetectConfig(_Validated):
    """Detector at run time (paper III-E). Owned by geosigns/detect.

    The pyramid (s_k = first_scale / scale_factor**k, k < n_scales; paper: 1, 1.3, 8) and the NMS
    overlaps (per class, global) default to the values stored in the model (None); set them to override. A
    first_scale above 1 upsamples the image so that signs smaller than a 32 px patch are found.
    """

    table: ClassVar[str] = "detect"

    n_scales: int | None = field(default=None, metadata=allowed(ge=1, le=32))  # as train forest --n-scales
    scale_factor: float | None = field(default=None, metadata=allowed(gt=1))  # > 1: each scale smaller
    first_scale: float | None = field(default=None, metadata=allowed(gt=0, le=4))  # 4: a 1080p frame at 4320p
    # lowest window score that becomes a candidate box; in [0, 1]
    t_min: float = field(default=0.2, metadata=allowed(gt=0, le=1))  # 0: every window a candidate (OOM)
    # NMS across classes: drop boxes overlapping a better one by IoU > this; in (0, 1]; default: the model's
    nms_iou: float | None = field(default=None, metadata=allowed(gt=0, le=1))
    class_nms_iou: float | None = field(default=None, metadata=allowed(gt=0, le=1))  # per class; (0, 1]
    gate: bool = True  # score only the windows the model's gate passes (geosigns/detect/gate.py); false:
    # every window, the exact path (models without a gate always take it)


PROJECTIONS = ("pinhole", "paper")  # geosigns.localize.project.PROJECTIONS


@dataclass(frozen=True)
class LocalizeConfig(_Validated):
    """Single-view projection and fusion (paper IV). Owned by geosigns/localize.

    GPS accuracies are the radius holding the true position 68 % of the time (Android's convention),
    i.e. 1.51 × the per-axis standard deviation; ingest converts other conventions (tour.toml ``[gps]
    accuracy_kind``).
    """

    table: ClassVar[str] = "localize"

    # or "paper": the linear AOV bearing and depth-as-range of Sec. IV
    projection: str = field(default="pinhole", metadata=allowed(choices=PROJECTIONS))
    gps_filter: bool = False  # paper VI-E: drop sightings with worse GPS than max_gps_accuracy_m. Off:
    # fusion weighs passes by their accuracy already, and the filter loses ~18 % of the signs
    # (benchmarks/localization)
    # None: the tour's mean accuracy, as in the paper; > 0
    max_gps_accuracy_m: float | None = field(default=None, metadata=allowed(gt=0))
    # farther sightings are dropped: the shipped detector's smallest box (15 px in a 1280-px 60° frame, 21
    # px in full HD) is a sign 44-47 m off, and a farther sign gets that box too, too large, so it is placed
    # too near and makes a duplicate; 60 -> 40 m: precision of fused signs 0.814 -> 0.873, recall 0.986 ->
    # 0.972 (benchmarks/tours, re-fused); > 0 (inf: none)
    max_distance_m: float = field(default=40.0, metadata=allowed(gt=0, infinite=True))
    default_gps_accuracy_m: float = field(default=5.0, metadata=allowed(gt=0))  # where a fix has none; > 0
    # heading error of one sighting (GPS course: ~3° at 5 m/s); > 0
    bearing_sigma_deg: float = field(default=3.0, metadata=allowed(gt=0))
    # relative error of the box-width distance; > 0
    distance_sigma_rel: float = field(default=0.1, metadata=allowed(gt=0))
    # prior share of signs not of the catalogue's size class, split between 0.7x and 1.25x of it (VwV-StVO
    # size classes 1 and 3 of a round sign: 420 / 750 mm on 600): the fit tries each (fit.fit_sign); a
    # class-1 sign read as class 2 is placed 43 % too far; in [0, 1) (0: every sign the catalogue's size)
    other_size_share: float = field(default=0.4, metadata=allowed(ge=0, lt=1))
    # GPS error correlation time (Gauss-Markov); passes split at gaps; > 0
    gps_correlation_s: float = field(default=30.0, metadata=allowed(gt=0))
    # max normalized distance between two sightings of one sign; > 0
    cluster_gate: float = field(default=3.5, metadata=allowed(gt=0))
    # groups this small may join a bigger one their rays point at; >= 0 (0: none)
    max_stray_size: int = field(default=2, metadata=allowed(ge=0))
    # ... if their distances are within this factor of the sign's; >= 1
    max_distance_ratio: float = field(default=1.6, metadata=allowed(ge=1))
    # sightings whose rays to the sign (bearings from the camera) differ more: different signs; in [0, 180]
    max_facing_diff_deg: float = field(default=60.0, metadata=allowed(ge=0, le=180))
    # a plate this close to a main sign facing the same way joins it; >= 0
    plate_merge_radius_m: float = field(default=2.5, metadata=allowed(ge=0))
    robust_scale: float = field(default=2.0, metadata=allowed(ge=0.1))  # Cauchy loss scale, in σ; >= 0.1
    # degrees of freedom the sightings' misfit must hold before it rescales bearing_sigma_deg and
    # distance_sigma_rel for the tour (checks.ray_noise_check); >= 0 (0: never, the configured noise)
    min_ray_residuals: int = field(default=30, metadata=allowed(ge=0))
    # signs a tour must hold before their size classes set its size-class prior (fit.size_class_shares);
    # >= 0 (0: never, other_size_share as configured)
    min_size_class_signs: int = field(default=20, metadata=allowed(ge=0))
    # main-sign groups of two classes this close, facing the same way and never in one frame: one sign
    # the detector named twice; >= 0 (0: off)
    same_post_radius_m: float = field(default=2.0, metadata=allowed(ge=0))
    # a sign seen in one frame only with a lower score is not mapped (its observations keep sign_id -1):
    # 0.7 lifted the precision of fused signs 0.23 -> 0.32 for one sign of 66 (benchmarks/tours); in [0, 1]
    # (0: map every sign)
    min_single_view_score: float = field(default=0.7, metadata=allowed(ge=0, le=1))
    # a sign whose centre its boxes put lower below the camera or higher above it (m, the tour's camera
    # pitch taken out) is not mapped: a false box below the horizon, which its small size puts far
    # away, would hang metres under the road. A sign's centre is >= ~0.6 m above the road, a camera
    # rides 0.8-1.8 m high, and 40 m on a 3 % grade is 1.2 m: -2.5 m; overhead gantries aside,
    # +5 m. (-inf / inf: no check; height.sign_heights)
    min_sign_height_m: float = field(default=-2.5, metadata=allowed(le=0, infinite=True))
    max_sign_height_m: float = field(default=5.0, metadata=allowed(ge=0, infinite=True))
    # signs seen at several distances a tour needs before its camera pitch is measured from them (the
    # vertical drift of their boxes as the rider nears); fewer: the pitch may be +-unknown_pitch_deg and the
    # height check allows for it; >= 1
    min_pitch_signs: int = field(default=3, metadata=allowed(ge=1))
    unknown_pitch_deg: float = field(default=10.0, metadata=allowed(ge=0, lt=90))
    # a plate (catalogue kind "plate") with no main sign near it is mapped on its own; false: not mapped
    # (a lone DE:1022-10 cannot be tagged, and most are false boxes)
    map_lone_plates: bool = False
    # factor on the 68 % radius: the scale at which the 17 GPS error conditions pooled hold 68 % (true boxes;
    # benchmarks/localization/accuracy.md, session 21: with the box-width rule, shared_error_m 0.25 and
    # the size-class mixture's own shares); > 0
    accuracy_scale: float = field(default=0.97, metadata=allowed(gt=0))
    # error per axis that every pass of a sign shares and no number of frames or passes averages away
    # (the track's geometry, camera pose and sign size): accuracy_m holds it in quadrature, so fusing many
    # rides keeps an honest radius; 0.25: about the simulator's fused error with exact GPS (0.22 m rms per
    # axis since session 21's box-width rule, 0.36 m before; benchmarks/localization/README.md); >= 0
    shared_error_m: float = field(default=0.25, metadata=allowed(ge=0))
    # two passes of one sign this far apart in time (or on different tours) have independent GPS errors, and
    # their disagreement measures the phone's real accuracy (checks.repeat_pass_check); > 0
    repeat_gap_s: float = field(default=600.0, metadata=allowed(gt=0))
    # accuracy_m is rescaled by what repeat passes measured once this many independent pass pairs did
    # (±11 % on the factor at 20); >= 0 (0: never)
    min_repeat_pairs: int = field(default=20, metadata=allowed(ge=0))


@dataclass(frozen=True)
class Config:
    filter: FilterConfig = field(default_factory=FilterConfig)
    detect: DetectConfig = field(default_factory=DetectConfig)
    localize: LocalizeConfig = field(default_factory=LocalizeConfig)

    def overlay(self, data: dict[str, Any], source: str = "config") -> Config:
        """Return a copy with ``{section: {key: value}}`` applied; unknown keys and bad values are errors.

        ``source`` (the tour.toml path) starts every error message.
        """
        sections = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        updated = dict(sections)
        for name, values in data.items():
            if name not in sections:
                continue  # other tables (camera, time, mount) belong to the tour format, not the config
            if not isinstance(values, dict):
                raise ConfigError(f"{source}: [{name}] must be a table of key = value")
            current = sections[name]
            known = {f.name for f in dataclasses.fields(current)}
            unknown = sorted(set(values) - known)
            if unknown:
                raise ConfigError(
                    f"{source}: unknown key(s) {', '.join(unknown)} in [{name}]; "
                    f"known keys: {', '.join(sorted(known))}"
                )
            for key, value in values.items():
                check_value(type(current), key, value, source)
            updated[name] = dataclasses.replace(current, **values)
        return Config(**updated)


# ---- checking ---------------------------------------------------------------------------------------


_RULES: dict[type, dict[str, Rule]] = {}


def rules(cls: type) -> dict[str, Rule]:
    """Each field's :class:`Rule`: kind and optionality from the annotation, range/choices from metadata."""
    if cls in _RULES:
        return _RULES[cls]
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        kind, optional = hints[f.name], False
        if typing.get_origin(kind) in (Union, types.UnionType):
            args = [a for a in typing.get_args(kind) if a is not type(None)]
            kind, optional = args[0], len(args) < len(typing.get_args(kind))
        if kind not in (float, int, bool, str):
            raise TypeError(f"{cls.__name__}.{f.name}: no rule for type {kind}")
        out[f.name] = Rule(kind, optional, f.metadata.get("range", Range()), f.metadata.get("choices", ()))
    _RULES[cls] = out
    return out


def check_value(cls: type[_Validated], key: str, value: Any, source: str | None = None) -> None:
    """Raise :class:`ConfigError` naming the source, table, key, value and what is allowed, if not allowed."""
    rule = rules(cls)[key]
    if not rule.accepts(value):
        where = f"{source} " if source else ""
        raise ConfigError(f"{where}[{cls.table}] {key} = {_show(value)}: expected {rule.text()}")


def option_type(cls: type[_Validated], key: str) -> click.ParamType:
    """The click type of a CLI option that sets ``cls.key``: the same range or choices as the config's."""
    import click

    from geosigns.options import FiniteFloatRange

    rule = rules(cls)[key]
    if rule.kind is str:
        return click.Choice(rule.choices)
    if rule.kind not in (int, float):
        raise TypeError(f"{cls.__name__}.{key} is a {rule.kind.__name__}: make it a flag")
    r = rule.range
    if rule.kind is int:
        lo = None if r.lo is None else int(r.lo)
        hi = None if r.hi is None else int(r.hi)
        return click.IntRange(min=lo, max=hi, min_open=r.lo_open, max_open=r.hi_open)
    return FiniteFloatRange(r.lo, r.hi, min_open=r.lo_open, max_open=r.hi_open, allow_inf=r.infinite)


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else str(x)


def _show(value: Any) -> str:
    """A value as the user wrote it: TOML's true/false, strings quoted."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)
