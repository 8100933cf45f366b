"""Defaults for every stage, as frozen dataclasses; overlaid by ``tour.toml`` and CLI options.

Each stage reads only its own section. Unknown keys in a config file are an error (typos must not
silently fall back to defaults). Values the paper gives in garbled units are interpreted here and the
interpretation is documented next to the field.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from geosigns.errors import GeosignsError


@dataclass(frozen=True)
class FilterConfig:
    """Motion filter (paper V-B). Owned by geosigns/filter.

    The paper's bandwidths "2 km/h²", "1.5 g" and "10 g" are read as Gaussian σ in seconds; the bump
    ratio is taken over the power of the acceleration norm minus its long-term mean (see
    geosigns/filter/motion.py). The speed-drop threshold is calibrated on the real SimRa rides so that
    the frames shrink about 5x, as in the paper (benchmarks/filter/reduction.md).
    """

    speed_sigma_s: float = 2.0  # σ of the derivative-of-Gaussian over GPS speed ("2 km/h²")
    speed_drop_threshold_mps2: float = 0.09  # keep where dv/dt < -threshold
    bump_short_sigma_s: float = 1.5  # "1.5 g"
    bump_long_sigma_s: float = 10.0  # "10 g"
    bump_k: float = 2.8  # keep where short/long > k
    dedup_min_distance_m: float | None = None  # de-duplication off unless set
    dedup_min_turn_deg: float | None = None


@dataclass(frozen=True)
class DetectConfig:
    """Detector at run time (paper III-E). Owned by geosigns/detect.

    The pyramid (s_k = first_scale / scale_factor**k, k < n_scales; paper: 1, 1.3, 8) and the per-class
    NMS overlap default to the values stored in the model (None); set them here to override. A
    first_scale above 1 upsamples the image so that signs smaller than a 32 px patch are found.
    """

    n_scales: int | None = None
    scale_factor: float | None = None
    first_scale: float | None = None
    t_min: float = 0.2
    nms_iou: float = 0.5
    class_nms_iou: float | None = None
    gate: bool = True  # score only the windows the model's gate passes (geosigns/detect/gate.py); false:
    # every window, the exact path (models without a gate always take it)


@dataclass(frozen=True)
class LocalizeConfig:
    """Single-view projection and fusion (paper IV). Owned by geosigns/localize.

    GPS accuracies are read as the radius holding the true position 68 % of the time (Android's
    convention), i.e. 1.515 × the per-axis standard deviation.
    """

    projection: str = "pinhole"  # or "paper": the linear AOV bearing and depth-as-range of Sec. IV
    gps_filter: bool = False  # paper VI-E: drop sightings with worse GPS than max_gps_accuracy_m. Off:
    # fusion weighs passes by their accuracy already, and the filter loses ~18 % of the signs
    # (benchmarks/localization)
    max_gps_accuracy_m: float | None = None  # None: the tour's mean accuracy, as in the paper
    max_distance_m: float = 60.0  # farther sightings (boxes of a few pixels) are dropped
    default_gps_accuracy_m: float = 5.0  # assumed where a fix reports no accuracy
    bearing_sigma_deg: float = 3.0  # heading error of one sighting (GPS course: ~3° at 5 m/s)
    distance_sigma_rel: float = 0.1  # relative error of the box-width distance
    gps_correlation_s: float = 30.0  # GPS error correlation time (Gauss-Markov); passes split at gaps
    cluster_gate: float = 3.5  # max normalized distance between two sightings of one sign
    max_stray_size: int = 2  # groups this small may join a bigger one their rays point at
    max_distance_ratio: float = 1.6  # ... if their distances are within this factor of the sign's
    max_facing_diff_deg: float = 60.0  # sightings whose camera headings differ more: different signs
    plate_merge_radius_m: float = 2.5  # a plate this close to a main sign facing the same way joins it
    robust_scale: float = 2.0  # Cauchy loss scale, in standard deviations
    # factor on the 68 % radius: 1.0 holds 77 % of simulated signs (seeds 0-3); 0.88 held 56 % (seeds 10-13)
    accuracy_scale: float = 1.0  # (benchmarks/localization)


@dataclass(frozen=True)
class Config:
    filter: FilterConfig = field(default_factory=FilterConfig)
    detect: DetectConfig = field(default_factory=DetectConfig)
    localize: LocalizeConfig = field(default_factory=LocalizeConfig)

    def overlay(self, data: dict[str, Any], source: str = "config") -> Config:
        """Return a copy with ``{section: {key: value}}`` applied; unknown sections/keys are errors."""
        sections = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        updated = dict(sections)
        for name, values in data.items():
            if name not in sections:
                continue  # other tables (camera, time, mount) belong to the tour format, not the config
            if not isinstance(values, dict):
                raise GeosignsError(f"{source}: [{name}] must be a table of key = value")
            current = sections[name]
            known = {f.name for f in dataclasses.fields(current)}
            unknown = sorted(set(values) - known)
            if unknown:
                raise GeosignsError(
                    f"{source}: unknown key(s) {', '.join(unknown)} in [{name}]; "
                    f"known keys: {', '.join(sorted(known))}"
                )
            updated[name] = dataclasses.replace(current, **values)
        return Config(**updated)
