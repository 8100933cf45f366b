"""The shipped cyclist-sign detector's data: rendered examples, GTSDB negatives, validation and test scenes.

There are no public photos of most of these signs, so examples are rendered from drawings (two per class:
the official drawing in ``<shared>/data/signs/DE-png`` and the project's own, ``geosigns.simulate.drawings``,
which the simulator paints into sample tours) with :mod:`geosigns.train.synth`, composited onto GTSDB
street frames. DE:267 exists in GTSRB (class 17): half of its examples are real GTSRB crops, one per
physical sign (track). Negatives: 2,000 random background patches (the paper), the real GTSDB signs of
other classes and rendered non-target signs as ``other``; hard negatives are mined by the recipe on
680×400 parts of training frames.

GTSDB frames are split by number: 0–399 training, 400–499 validation (t_c, the choice of head), 500–599
test. Frames showing a GTSRB-17 (= DE:267) sign are in none of them; they score DE:267 on real photos.
The window gate learns from rendered scenes on training frames, frames of simulated tours and real
GTSDB training frames with all their signs.

``benchmarks/default_model/build.py`` puts these together and calls
:func:`geosigns.train.recipe.train_recipe`.
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd

from geosigns.catalogue import Catalogue
from geosigns.config import DetectConfig
from geosigns.detect import boxes as bx
from geosigns.detect.model import BACKGROUND, OTHER, ScaleConfig
from geosigns.evaluate.detection import truth_boxes
from geosigns.evaluate.labelled import LabelledImage
from geosigns.images import read_image
from geosigns.train import synth
from geosigns.train.examples import ExampleSet, read_box_csv, sample_background
from geosigns.train.finetune import CANVAS_PX

log = logging.getLogger(__name__)

GTSRB_267 = 17
TRAIN_FRAMES = range(0, 400)
VAL_FRAMES = range(400, 500)
TEST_FRAMES = range(500, 600)
EVAL_CROP_PX = (680, 400)
"""Validation/test scenes and mining frames are a random 680×400 part (a quarter) of a GTSDB frame."""
SIGNS_PER_SCENE = (2, 4)
SCALES = ScaleConfig(first_scale=1.6, n_scales=8, factor=1.3, max_width_px=1360)
"""The shipped pyramid: windows of 20–125 px, i.e. sign boxes of 15–94 px, so that the 11–30 px signs of
phone frames (960×540 sample tours) are found, up to signs of about 130 px (matched at IoU > 0.5). For
frames wider than GTSDB's 1,360 px (the frames it was validated on) it starts lower in proportion: in
full HD, boxes from 21 px (a sign 47 m off at 60°), as far as a 1,280 px frame sees with 15 px."""
GTSDB_DETECT = DetectConfig(first_scale=1.0)
"""Real GTSDB frames (1360×800, signs 16–128 px) are scanned with the paper's pyramid from scale 1."""
SYNTH = synth.SynthConfig(sign_width_px=(11.0, 110.0))
N_BACKGROUND = 2000
SEED = 0
VALIDATION_SEED = SEED + 1
TEST_SEED = SEED + 2
GATE_SCENE_SEED = 321
GATE_SIM_SEEDS = (101, 102, 103)
"""Simulated tours the gate learns from (the sample tour in sample_tours/ is seed 9)."""


@dataclass(frozen=True)
class SharedData:
    """Where the shared data sets are (``../shared`` beside the repository)."""

    root: Path

    @property
    def gtsdb(self) -> Path:
        return self.root / "data" / "gtsdb"

    @property
    def gtsrb(self) -> Path:
        return self.root / "data" / "gtsrb"

    @property
    def signs_png(self) -> Path:
        return self.root / "data" / "signs" / "DE-png"

    def missing(self) -> list[Path]:
        """The needed files that are not there (empty: all present)."""
        needed = (self.gtsdb / "gt.txt", self.gtsrb / "Train.csv", self.signs_png)
        return [p for p in needed if not p.exists()]

    def skip_line(self) -> str | None:
        """The ``skip:`` line a script prints and exits 0 on when needed files are missing (None: all
        present), so that a checkout without ../shared runs every benchmark to a clear message."""
        missing = self.missing()
        if not missing:
            return None
        return f"skip: shared data not found ({', '.join(map(str, missing))}); see ../shared/README.md"

    def frames_with_267(self) -> set[int]:
        gt = synth.read_gtsdb_boxes(self.gtsdb / "gt.txt")
        return {n for n, found in gt.items() if any(c == GTSRB_267 for _, c in found)}

    def split(self, numbers: range, limit: int | None = None) -> list[int]:
        """Frame numbers of one part of the split, without the GTSRB-17 frames (the first ``limit``)."""
        with_267 = self.frames_with_267()
        return [n for n in numbers if n not in with_267][:limit]


def sign_templates(catalogue: Catalogue, shared: SharedData) -> list[synth.Template]:
    """Two drawings per class: the official one (shared) and the project's own (what sample tours show)."""
    from geosigns.simulate import drawings

    out = []
    for sign in catalogue.signs:
        assert sign.template is not None
        png = shared.signs_png / Path(sign.template).with_suffix(".png").name
        out.append(synth.template_from_png(png, sign.code))
        rgba = cv2.cvtColor(np.ascontiguousarray(drawings.draw_sign(sign)), cv2.COLOR_BGRA2RGBA)
        out.append(synth.Template(sign.code, rgba, f"geosigns.simulate.drawings:{sign.code}"))
    return out


def distractor_templates(catalogue: Catalogue, shared: SharedData) -> list[synth.Template]:
    """The other signs drawn in the shared data (205, 206, 250, 254, 350, 357, 1000-33, ...)."""
    own = {Path(s.template).with_suffix(".png").name for s in catalogue.signs if s.template}
    return [
        synth.template_from_png(p, OTHER) for p in sorted(shared.signs_png.glob("*.png")) if p.name not in own
    ]


def gtsrb17_rows(n: int, seed: int, shared: SharedData) -> list[tuple[str, int, int, int, int, str]]:
    """n real GTSRB-17 crops as box rows (exclusive corners), one per physical sign (track) while tracks
    last; crop i depends only on (seed, i), so smaller sets are the start of larger ones."""
    with (shared.gtsrb / "Train.csv").open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["ClassId"]) == GTSRB_267]
    tracks: dict[str, list[dict[str, str]]] = {}
    for r in rows:
        tracks.setdefault(Path(r["Path"]).stem.split("_")[1], []).append(r)
    names = sorted(tracks)
    order = [names[i] for i in np.random.default_rng(seed).permutation(len(names))]
    out = []
    for i in range(n):
        track = tracks[order[i % len(order)]]
        r = track[int(synth.example_rng(seed, GTSRB_267, i).integers(len(track)))]
        box = (int(r["Roi.X1"]), int(r["Roi.Y1"]), int(r["Roi.X2"]) + 1, int(r["Roi.Y2"]) + 1)
        out.append((str((shared.gtsrb / r["Path"]).resolve()), *box, "DE:267"))
    return out


def write_rows(path: Path, rows: Sequence[tuple[object, ...]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(synth.BOX_COLUMNS)
        writer.writerows(rows)
    return path


def training_examples(
    n: int,
    work: Path,
    catalogue: Catalogue,
    backgrounds: Sequence[synth.Background],
    shared: SharedData,
    cfg: synth.SynthConfig = SYNTH,
) -> tuple[ExampleSet, dict[str, Any]]:
    """n examples per class: rendered (alternating the two drawings), DE:267 half real GTSRB crops."""
    codes = [*catalogue.codes, OTHER]
    signs = sign_templates(catalogue, shared)
    others = distractor_templates(catalogue, shared)
    n_real = n // 2
    rendered = [t for t in signs if t.code != "DE:267"]
    images = list(synth.synthesize(rendered, backgrounds, n, SEED, cfg, others))
    images += synth.synthesize(
        [t for t in signs if t.code == "DE:267"], backgrounds, n - n_real, SEED, cfg, others
    )
    folder = work / f"train-{n}"
    synth_csv = synth.write_box_dataset(images, folder, unlabelled_as=OTHER)
    real_csv = write_rows(folder / "gtsrb17.csv", gtsrb17_rows(n_real, SEED, shared))
    examples = ExampleSet.concat([read_box_csv(synth_csv, codes), read_box_csv(real_csv, codes)])
    record = {
        "rendered_csv": str(synth_csv),
        "gtsrb17_csv": str(real_csv),
        "per_class": {c: k for c, k in examples.counts().items() if c != OTHER},
        "rendered_others": int(examples.counts().get(OTHER, 0)),
    }
    return examples, record


def gtsdb_other_signs(backgrounds: Sequence[synth.Background], work: Path) -> ExampleSet:
    """The real annotated GTSDB signs on the training frames (none is a target class there) as ``other``."""
    rows = [(str(Path(b.source).resolve()), *box, OTHER) for b in backgrounds for box in b.keep_clear]
    return read_box_csv(write_rows(work / "gtsdb-other.csv", rows), [OTHER])


def background_patches(backgrounds: Sequence[synth.Background], n: int = N_BACKGROUND) -> ExampleSet:
    """n random background windows from the frames, none touching an annotated sign."""
    paths = [Path(b.source) for b in backgrounds]
    avoid = {Path(b.source): np.array(b.keep_clear, dtype=np.float64).reshape(-1, 4) for b in backgrounds}
    patches = sample_background(paths, n, np.random.default_rng(SEED), avoid=avoid)
    assert set(patches.labels) <= {BACKGROUND}
    return patches


def random_crop(background: synth.Background, rng: np.random.Generator) -> synth.Background:
    height, width = background.rgb.shape[:2]
    cw, ch = EVAL_CROP_PX
    return background.crop(int(rng.integers(width - cw + 1)), int(rng.integers(height - ch + 1)), cw, ch)


def eval_scenes(
    backgrounds: Sequence[synth.Background],
    catalogue: Catalogue,
    seed: int,
    folder: Path,
    shared: SharedData,
    cfg: synth.SynthConfig = SYNTH,
) -> list[LabelledImage]:
    """One scene per frame: a random quarter of it with 2–4 rendered target signs (and maybe a distractor)."""
    rng = np.random.default_rng(seed)
    crops = [random_crop(b, rng) for b in backgrounds]
    scenes = list(
        synth.synthesize_scenes(
            sign_templates(catalogue, shared),
            crops,
            SIGNS_PER_SCENE,
            seed,
            cfg,
            distractor_templates(catalogue, shared),
        )
    )
    synth.write_box_dataset(scenes, folder)  # for inspection and for `geosigns detect` by hand
    return [
        LabelledImage(
            f"{folder.name}/{i:06d}", truth_boxes([(p.box_xyxy, p.code) for p in s.boxes]), pixels=s.rgb
        )
        for i, s in enumerate(scenes)
    ]


def mining_frames(
    backgrounds: Sequence[synth.Background], n_frames: int, seed: int = SEED
) -> list[LabelledImage]:
    """Random 680×400 parts of ``n_frames`` training frames, truth = their annotated signs (kept clear)."""
    rng = np.random.default_rng(seed)
    picks = [
        random_crop(backgrounds[int(i)], rng) for i in rng.choice(len(backgrounds), n_frames, replace=False)
    ]
    return [
        LabelledImage(b.source, truth_boxes([(box, "sign") for box in b.keep_clear]), pixels=b.rgb)
        for b in picks
    ]


def real_267_images(shared: SharedData) -> list[LabelledImage]:
    """Every GTSDB frame that shows a GTSRB-17 sign; truth = those signs as DE:267."""
    gt = synth.read_gtsdb_boxes(shared.gtsdb / "gt.txt")
    out = []
    for number in sorted(gt):
        boxes = [(b, "DE:267") for b, c in gt[number] if c == GTSRB_267]
        if boxes:
            path = shared.gtsdb / f"{number:05d}.jpg"
            out.append(LabelledImage(f"gtsdb/{number:05d}", truth_boxes(boxes), path=path))
    return out


def real_sign_frames(shared: SharedData, numbers: Sequence[int]) -> list[LabelledImage]:
    """GTSDB frames with every annotated sign (any class) as truth: the gate must learn real signs too
    (trained on rendered ones alone it lost 16 % of the real DE:267)."""
    gt = synth.read_gtsdb_boxes(shared.gtsdb / "gt.txt")
    return [
        LabelledImage(
            f"gtsdb/{n:05d}",
            truth_boxes([(b, "sign") for b, _ in gt.get(n, [])]),
            path=shared.gtsdb / f"{n:05d}.jpg",
        )
        for n in numbers
    ]


def resized_frames(frames: Sequence[LabelledImage], size_px: tuple[int, int]) -> list[LabelledImage]:
    """``frames`` resized to ``size_px`` (w, h), their boxes scaled along: a phone's full-HD frame shows
    the same street larger than GTSDB's 1360×800, so its textures reach other pyramid scales (the false
    boxes on full-HD frames are not those on the native ones)."""
    out = []
    for im in frames:
        rgb = im.rgb()
        sx, sy = size_px[0] / rgb.shape[1], size_px[1] / rgb.shape[0]
        xyxy = np.asarray(im.truth.xyxy, dtype=np.float64).reshape(-1, 4) * [sx, sy, sx, sy]
        truth = bx.Boxes(xyxy, im.truth.scores, im.truth.labels)
        pixels = cv2.resize(rgb, size_px, interpolation=cv2.INTER_LINEAR)
        out.append(LabelledImage(f"{im.name}@{size_px[0]}x{size_px[1]}", truth, pixels=pixels))
    return out


def tour_frames(tour: Path, step: int = 1) -> list[LabelledImage]:
    """The frames of a simulated tour with their true boxes (``truth_detections.csv``)."""
    truth = pd.read_csv(tour / "truth_detections.csv", dtype={"file": str, "class": str})
    out = []
    for name in sorted(p.name for p in (tour / "images").glob("*.jpg"))[::step]:
        rows = truth[truth["file"] == name]
        xyxy = rows[["x1", "y1", "x2", "y2"]].to_numpy(np.float64)
        items = [(tuple(r), str(c)) for r, c in zip(xyxy, rows["class"], strict=True)]
        out.append(LabelledImage(f"{tour.name}/{name}", truth_boxes(items), path=tour / "images" / name))
    return out


def simulated_frames(work: Path, n_frames: int, seeds: Sequence[int] = GATE_SIM_SEEDS) -> list[LabelledImage]:
    """Frames of simulated tours (made under ``work`` once) with their true boxes."""
    from geosigns.simulate import SimulationConfig, simulate_tour

    out = []
    for seed in seeds:
        tour = work / f"sim-{seed}"
        if not (tour / "truth_detections.csv").exists():
            simulate_tour(tour, SimulationConfig(seed=seed, n_frames=n_frames), force=True)
        out += tour_frames(tour)
    return out


def gate_frames(
    catalogue: Catalogue,
    shared: SharedData,
    work: Path,
    n_scenes: int = 160,
    n_sim_frames: int = 40,
    n_real: int = 60,
) -> tuple[list[LabelledImage], str]:
    """The window gate's frames and a line saying what they are: rendered scenes on the first
    ``n_scenes`` training frames, ``n_sim_frames`` frames of each simulated tour, and the last ``n_real``
    training frames that show signs (other frames than the scenes')."""
    numbers = shared.split(TRAIN_FRAMES, n_scenes)
    scenes = eval_scenes(
        synth.gtsdb_backgrounds(shared.gtsdb, numbers),
        catalogue,
        GATE_SCENE_SEED,
        work / "gate-train",
        shared,
    )
    gt = synth.read_gtsdb_boxes(shared.gtsdb / "gt.txt")
    with_signs = [n for n in shared.split(TRAIN_FRAMES)[::-1] if gt.get(n)][:n_real]
    sims = simulated_frames(work, n_sim_frames) if n_sim_frames else []
    frames = [*scenes, *sims, *real_sign_frames(shared, with_signs)]
    line = (
        f"{len(scenes)} rendered scenes on GTSDB training frames + {len(sims)} frames of simulated tours "
        f"(seeds {list(GATE_SIM_SEEDS)}) + {len(with_signs)} real GTSDB training frames with all their signs"
    )
    return frames, line


# ---- the trained model: CNN^F fine-tuned on many rendered windows (geosigns.train.finetune) ---------------


def rendered_windows(
    n_per_class: int,
    catalogue: Catalogue,
    backgrounds: Sequence[synth.Background],
    shared: SharedData,
    seed: int = SEED,
    per_box: int = 3,
    cfg: synth.SynthConfig = SYNTH,
    near_misses: int = 2,
) -> ExampleSet:
    """Windows of ``n_per_class`` rendered single-sign images per class (both drawings, companions and
    distractors as ``other``), with their near misses and background (:func:`windows.image_windows`)."""
    from geosigns.train import windows

    signs = sign_templates(catalogue, shared)
    others = distractor_templates(catalogue, shared)
    parts = []
    for i, image in enumerate(synth.synthesize(signs, backgrounds, n_per_class, seed, cfg, others)):
        boxes = np.array([p.box_xyxy for p in image.placements], dtype=np.float64).reshape(-1, 4)
        labels = [p.code if p.labelled else OTHER for p in image.placements]
        rng = synth.example_rng(seed, 7, i)
        parts.append(
            windows.image_windows(
                image.rgb, boxes, labels, rng, f"rendered-{i}", per_box, near_misses, canvas_px=CANVAS_PX
            )
        )
    return ExampleSet.concat(parts)


def gtsrb_windows(shared: SharedData, n_267: int, n_other_per_class: int, seed: int = SEED) -> ExampleSet:
    """Real GTSRB training crops as windows: class 17 as DE:267 (one per track while tracks last), every
    other class as ``other`` (the real signs a rider passes most)."""
    from geosigns.detect.crops import crop_canvas
    from geosigns.train import windows
    from geosigns.train.gtsrb import read_index

    index = read_index(shared.gtsrb, "train")
    rows = [(*r[:5], "DE:267") for r in gtsrb17_rows(n_267, seed, shared)]
    rng = np.random.default_rng(seed)
    for _, group in index[index["class_id"] != GTSRB_267].groupby("class_id"):
        picks = group.iloc[rng.permutation(len(group))[:n_other_per_class]]
        rows += [
            (str(path), int(x1), int(y1), int(x2) + 1, int(y2) + 1, OTHER)
            for path, x1, y1, x2, y2 in picks[["path", "x1", "y1", "x2", "y2"]].itertuples(index=False)
        ]
    patches, labels, sources = [], [], []
    for k, (path, x1, y1, x2, y2, label) in enumerate(rows):
        image = read_image(Path(path))
        for window in windows.box_windows((x1, y1, x2, y2), 1, synth.example_rng(seed, 17, k)):
            patches.append(crop_canvas(image, window, CANVAS_PX))
            labels.append(label)
            sources.append(f"{path}:{x1},{y1},{x2},{y2}")
    return ExampleSet(np.stack(patches), np.array(labels, object), np.array(sources, object))


def frame_windows(backgrounds: Sequence[synth.Background], per_frame: int, seed: int = SEED) -> ExampleSet:
    """Windows of whole street frames: their annotated (non-target) signs as ``other``, ``per_frame``
    background windows touching no sign."""
    from geosigns.train import windows

    parts = []
    for i, b in enumerate(backgrounds):
        boxes = np.array(b.keep_clear, dtype=np.float64).reshape(-1, 4)
        rng = synth.example_rng(seed, 11, i)
        parts.append(
            windows.image_windows(
                b.rgb, boxes, [OTHER] * len(boxes), rng, b.source, 2, 1, per_frame, canvas_px=CANVAS_PX
            )
        )
    return ExampleSet.concat(parts)


def street_photos(shared: SharedData, numbers: range = TEST_FRAMES) -> tuple[Path, ...]:
    """GTSDB frames that show no catalogue sign, as photos to stand simulated posts in front of (other
    signs, cars and walls stay: a street's clutter); by default the test frames, never trained on."""
    frames = sign_free_frames(shared, numbers, other_signs=True)
    return tuple(Path(f.path).resolve() for f in frames if f.path is not None)


def sign_free_frames(
    shared: SharedData,
    numbers: range,
    size_px: tuple[int, int] | None = None,
    other_signs: bool = False,
) -> list[LabelledImage]:
    """GTSDB frames with no annotated sign (truth empty), optionally resized to ``size_px`` (w, h), e.g.
    full HD: every box on them is a false one, unless the frame shows a sign GTSDB does not annotate.

    ``other_signs`` also takes the frames whose annotated signs are none of the catalogue's (every GTSDB
    class but GTSRB-17, DE:267): a ride passes far more warning, speed and keep-right signs than
    cyclist signs, and a box of a catalogue class on one of them is as false as one on a wall."""
    gt = synth.read_gtsdb_boxes(shared.gtsdb / "gt.txt")
    with_267 = shared.frames_with_267()
    out = [
        LabelledImage(f"gtsdb/{n:05d}", truth_boxes([]), path=shared.gtsdb / f"{n:05d}.jpg")
        for n in numbers
        if n not in with_267 and (other_signs or not gt.get(n))
    ]
    return out if size_px is None else resized_frames(out, size_px)
