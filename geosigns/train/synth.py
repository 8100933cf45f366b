"""Training examples generated from sign templates, composited onto real street images.

Most cyclist signs have no public photos, so a class is learnt from its official drawing: each example is
the template seen through a random camera (perspective, scale, rotation), under random light (gain, colour
cast, shading, fading), in context (a pole, a plate or main sign next to it, partial occlusion), pasted
onto a real street image away from its annotated signs, and then degraded the way a phone frame is
(motion / defocus blur, noise, JPEG artefacts). Every example is drawn from its own generator seeded by
``(seed, index)``, so a dataset is reproducible and any one example can be regenerated alone.

Output is either full images with a box file (``image,x1,y1,x2,y2,class`` — the format people label in)
or a crops folder ``DIR/<code>/*.png``.
"""

from __future__ import annotations

import csv
import logging
import math
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from geosigns.atomic import atomic_path
from geosigns.errors import DatasetError
from geosigns.evaluate.labelled import BOX_COLUMNS
from geosigns.images import read_image

log = logging.getLogger(__name__)

"""Columns of a box file; coordinates are pixels of the image, x2/y2 exclusive."""

BoxXyxy = tuple[int, int, int, int]


@dataclass(frozen=True)
class Template:
    """One drawing of a sign: RGBA pixels whose alpha marks the sign face."""

    code: str
    rgba: np.ndarray = field(repr=False)
    source: str = ""

    def __post_init__(self) -> None:
        if self.rgba.dtype != np.uint8 or self.rgba.ndim != 3 or self.rgba.shape[2] != 4:
            raise DatasetError(
                f"template {self.source or self.code} must be RGBA uint8 (H, W, 4), "
                f"got {self.rgba.dtype} {self.rgba.shape}"
            )
        if not (self.rgba[..., 3] > 127).any():
            raise DatasetError(
                f"template {self.source or self.code} is fully transparent; use an RGBA drawing"
            )


@dataclass(frozen=True)
class Background:
    """A street image and the boxes on it that must stay visible (annotated signs)."""

    rgb: np.ndarray = field(repr=False)
    keep_clear: tuple[BoxXyxy, ...] = ()
    source: str = ""

    def crop(self, x: int, y: int, width_px: int, height_px: int) -> Background:
        """The part of the image at (x, y) of the given size, with the keep-clear boxes it contains."""
        h, w = self.rgb.shape[:2]
        if min(x, y) < 0 or x + width_px > w or y + height_px > h:
            raise DatasetError(
                f"crop {width_px}×{height_px} at ({x}, {y}) lies outside {self.source} ({w}×{h} px)"
            )
        clear = tuple(
            (x1 - x, y1 - y, x2 - x, y2 - y)
            for x1, y1, x2, y2 in self.keep_clear
            if x1 < x + width_px and x < x2 and y1 < y + height_px and y < y2
        )
        return Background(self.rgb[y : y + height_px, x : x + width_px], clear, f"{self.source}@{x},{y}")


@dataclass(frozen=True)
class SynthConfig:
    """Ranges of the random variations; the defaults span what phone frames from a bicycle show."""

    canvas_px: int = 256
    """Side of a training image (a crop of the background around the sign)."""
    sign_width_px: tuple[float, float] = (18.0, 120.0)
    """Sign width in the output image, drawn log-uniformly (GTSDB signs are 16–128 px)."""
    background_zoom: tuple[float, float] = (0.7, 1.5)
    """Scale applied to the background crop, so texture scale varies independently of the sign."""
    yaw_deg: float = 45.0
    pitch_deg: float = 15.0
    roll_deg: float = 8.0
    focal_widths: tuple[float, float] = (1.5, 6.0)
    """Camera focal length in sign widths: small values give strong perspective (a sign seen up close)."""
    gain: tuple[float, float] = (0.45, 1.3)
    colour_cast: float = 0.1
    shading: float = 0.35
    """Largest relative brightness change across the sign face (a linear shadow or sunlit edge)."""
    fading: tuple[float, float] = (0.0, 0.4)
    """Blend towards grey: old, dirty or overexposed signs."""
    pole_probability: float = 0.7
    companion_probability: float = 0.3
    """Chance of a second sign on the same pole (a plate under a main sign, a main sign over a plate)."""
    distractor_probability: float = 0.3
    """Chance of an unlabelled other sign somewhere in the image (a hard negative next to the positive)."""
    occlusion_probability: float = 0.25
    occlusion_fraction: tuple[float, float] = (0.05, 0.3)
    motion_blur_px: tuple[float, float] = (0.0, 6.0)
    motion_blur_probability: float = 0.5
    defocus_sigma_px: tuple[float, float] = (0.0, 1.2)
    noise_sigma: tuple[float, float] = (0.0, 7.0)
    """Gaussian sensor noise, in 8-bit grey levels."""
    jpeg_quality: tuple[int, int] = (35, 95)


@dataclass(frozen=True)
class Placement:
    """A sign drawn on a synthetic image; ``labelled`` is False for distractors (other signs)."""

    code: str
    box_xyxy: BoxXyxy
    labelled: bool = True


@dataclass(frozen=True)
class SynthImage:
    rgb: np.ndarray = field(repr=False)
    placements: tuple[Placement, ...]

    @property
    def boxes(self) -> list[Placement]:
        return [p for p in self.placements if p.labelled]


def template_from_png(path: Path, code: str) -> Template:
    """Read an RGBA drawing; a file without alpha gets an opaque one (the whole image is the sign)."""
    data = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if data is None:
        raise DatasetError(f"cannot read sign template {path}; expected a PNG drawing")
    if data.ndim == 2:
        data = cv2.cvtColor(data, cv2.COLOR_GRAY2BGRA)
    elif data.shape[2] == 3:
        data = cv2.cvtColor(data, cv2.COLOR_BGR2BGRA)
    if data.dtype != np.uint8:
        data = (data / 257).astype(np.uint8)
    return Template(code=code, rgba=cv2.cvtColor(data, cv2.COLOR_BGRA2RGBA), source=str(path))


def read_gtsdb_boxes(gt_path: Path) -> dict[int, list[tuple[BoxXyxy, int]]]:
    """GTSDB ``gt.txt`` (``ImgNo.ppm;x1;y1;x2;y2;ClassId``, inclusive pixels) → image number → boxes.

    Boxes are returned with exclusive x2/y2. Images are matched by number because the shared copy is
    JPEG while gt.txt still names ``.ppm`` files.
    """
    try:
        lines = gt_path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise DatasetError(f"cannot read GTSDB annotations {gt_path}: {exc.strerror}") from exc
    boxes: dict[int, list[tuple[BoxXyxy, int]]] = {}
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        parts = line.strip().split(";")
        try:
            if len(parts) != 6:
                raise ValueError(f"{len(parts)} fields")
            number = int(Path(parts[0]).stem)
            x1, y1, x2, y2, class_id = (int(p) for p in parts[1:])
        except ValueError as exc:
            raise DatasetError(
                f"{gt_path} line {n} is malformed ({exc}); expected ImgNo.ppm;x1;y1;x2;y2;ClassId"
            ) from exc
        boxes.setdefault(number, []).append(((x1, y1, x2 + 1, y2 + 1), class_id))
    return boxes


def gtsdb_boxes(
    gt: dict[int, list[tuple[BoxXyxy, int]]], number: int, classes: Sequence[int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """One GTSDB frame's boxes (N, 4; exclusive x2/y2) and class ids (N,) from :func:`read_gtsdb_boxes`,
    only those of ``classes`` when given (the benchmarks' shared reader of the annotations)."""
    found = [(b, c) for b, c in gt.get(number, []) if classes is None or c in classes]
    xyxy = np.array([b for b, _ in found], dtype=np.float64).reshape(-1, 4)
    return xyxy, np.array([c for _, c in found], dtype=np.int64)


def gtsdb_backgrounds(
    gtsdb_dir: Path, numbers: Sequence[int], exclude_classes: Sequence[int] = ()
) -> list[Background]:
    """Load GTSDB frames as backgrounds; frames showing any of ``exclude_classes`` are skipped whole.

    Excluding a class keeps real photos of a target sign out of the negatives and keeps those frames
    free for evaluation.
    """
    gt = read_gtsdb_boxes(gtsdb_dir / "gt.txt")
    excluded = set(exclude_classes)
    out = []
    for number in numbers:
        annotated = gt.get(number, [])
        if any(c in excluded for _, c in annotated):
            continue
        path = gtsdb_dir / f"{number:05d}.jpg"
        if not path.exists():
            raise DatasetError(f"GTSDB image {path} is missing; expected {gtsdb_dir} to hold 00000.jpg ...")
        out.append(Background(read_image(path), tuple(b for b, _ in annotated), str(path)))
    if not out:
        raise DatasetError(f"no usable GTSDB background among {len(numbers)} image numbers in {gtsdb_dir}")
    return out


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _log_uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(math.exp(rng.uniform(math.log(bounds[0]), math.log(bounds[1]))))


def _rotation(yaw_rad: float, pitch_rad: float, roll_rad: float) -> np.ndarray:
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return rz @ ry @ rx


def warp_sign(template: Template, width_px: float, rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """The template seen by a pinhole camera at a random angle, about ``width_px`` wide, premultiplied RGBA.

    Returns float32 (h, w, 4) with colour premultiplied by alpha, so that bilinear resampling does not
    bleed the colour of transparent pixels into the sign's edge.
    """
    h, w = template.rgba.shape[:2]
    # Downscale with area averaging first: warping a 256 px drawing straight to 20 px would alias.
    pre = min(1.0, 2.0 * width_px / w)
    src = template.rgba
    if pre < 1.0:
        src = cv2.resize(src, (max(2, round(w * pre)), max(2, round(h * pre))), interpolation=cv2.INTER_AREA)
    sh, sw = src.shape[:2]
    rgba = src.astype(np.float32) / 255.0
    rgba[..., :3] *= rgba[..., 3:4]

    rot = _rotation(
        math.radians(rng.uniform(-cfg.yaw_deg, cfg.yaw_deg)),
        math.radians(rng.uniform(-cfg.pitch_deg, cfg.pitch_deg)),
        math.radians(rng.uniform(-cfg.roll_deg, cfg.roll_deg)),
    )
    focal = _uniform(rng, cfg.focal_widths) * sw
    corners = np.array([[0, 0], [sw, 0], [sw, sh], [0, sh]], dtype=np.float64)
    plane = np.column_stack([corners - [sw / 2, sh / 2], np.zeros(4)])
    cam = plane @ rot.T + [0.0, 0.0, focal]
    projected = focal * cam[:, :2] / cam[:, 2:3]
    projected -= projected.min(axis=0)
    scale = width_px / max(projected[:, 0].max(), 1e-6)
    projected *= scale
    pad = 2.0
    projected += pad
    out_w = math.ceil(projected[:, 0].max() + pad)
    out_h = math.ceil(projected[:, 1].max() + pad)
    homography = cv2.getPerspectiveTransform(corners.astype(np.float32), projected.astype(np.float32))
    warped = cv2.warpPerspective(
        rgba,
        homography,
        (out_w, out_h),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return _light(warped, rng, cfg)


def _light(premult: np.ndarray, rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """Gain, colour cast, fading and a linear shading ramp on the sign face (premultiplied RGBA)."""
    alpha = premult[..., 3:4]
    colour = premult[..., :3]
    fade = _uniform(rng, cfg.fading)
    washed = 0.5 * colour.mean(axis=2, keepdims=True) + 0.5 * 0.8 * alpha  # desaturated and lifted
    colour = (1 - fade) * colour + fade * washed
    h, w = alpha.shape[:2]
    angle = rng.uniform(0, 2 * math.pi)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    ramp = (math.cos(angle) * (xs / max(w - 1, 1) - 0.5) + math.sin(angle) * (ys / max(h - 1, 1) - 0.5)) * 2
    shade = 1.0 + rng.uniform(-cfg.shading, cfg.shading) * ramp[..., None]
    cast = 1.0 + rng.uniform(-cfg.colour_cast, cfg.colour_cast, size=3).astype(np.float32)
    gain = _log_uniform(rng, cfg.gain)
    colour = np.clip(colour * shade * cast * gain, 0.0, alpha)
    return np.concatenate([colour, alpha], axis=2).astype(np.float32)


def _paste(canvas: np.ndarray, premult: np.ndarray, x: int, y: int) -> BoxXyxy | None:
    """Alpha-composite premultiplied RGBA onto a float RGB canvas; the tight box of the visible face."""
    ch, cw = canvas.shape[:2]
    h, w = premult.shape[:2]
    x1, y1, x2, y2 = max(x, 0), max(y, 0), min(x + w, cw), min(y + h, ch)
    if x1 >= x2 or y1 >= y2:
        return None
    patch = premult[y1 - y : y2 - y, x1 - x : x2 - x]
    alpha = patch[..., 3:4]
    canvas[y1:y2, x1:x2] = canvas[y1:y2, x1:x2] * (1 - alpha) + patch[..., :3]
    rows = np.flatnonzero((alpha[..., 0] > 0.5).any(axis=1))
    cols = np.flatnonzero((alpha[..., 0] > 0.5).any(axis=0))
    if rows.size == 0:
        return None
    return (x1 + int(cols[0]), y1 + int(rows[0]), x1 + int(cols[-1]) + 1, y1 + int(rows[-1]) + 1)


def _draw_pole(
    canvas: np.ndarray, centre_x: float, top_y: float, width_px: float, rng: np.random.Generator
) -> None:
    """A grey cylinder from under the sign to the image bottom (shaded across, as a round pole is)."""
    ch, cw = canvas.shape[:2]
    half = max(1.0, width_px / 2)
    x1, x2 = max(0, int(centre_x - half)), min(cw, math.ceil(centre_x + half))
    y1 = max(0, int(top_y))
    if x1 >= x2 or y1 >= ch:
        return
    base = rng.uniform(0.3, 0.75)
    xs = (np.arange(x1, x2) + 0.5 - centre_x) / half
    profile = base * (1.15 - 0.45 * xs**2)
    canvas[y1:, x1:x2] = np.clip(profile, 0, 1)[None, :, None] * (1 + rng.uniform(-0.05, 0.05, size=3))


def _occlude(canvas: np.ndarray, box: BoxXyxy, rng: np.random.Generator, cfg: SynthConfig) -> None:
    """Cover part of a sign with an ellipse of texture taken from elsewhere in the image (a branch, a car)."""
    x1, y1, x2, y2 = box
    bw, bh = x2 - x1, y2 - y1
    ch, cw = canvas.shape[:2]
    fraction = _uniform(rng, cfg.occlusion_fraction)
    aspect = _log_uniform(rng, (0.4, 2.5))
    area = fraction * bw * bh * 4 / math.pi
    rx = max(1.0, math.sqrt(area * aspect) / 2)
    ry = max(1.0, math.sqrt(area / aspect) / 2)
    side = rng.integers(4)  # occluders come in from one edge of the sign
    cx = [x1, x2, rng.uniform(x1, x2), rng.uniform(x1, x2)][side]
    cy = [rng.uniform(y1, y2), rng.uniform(y1, y2), y1, y2][side]
    outline = np.zeros((ch, cw), np.float32)
    cv2.ellipse(
        outline, (round(cx), round(cy)), (round(rx), round(ry)), float(rng.uniform(0, 180)), 0, 360, 1.0, -1
    )
    mask = cv2.GaussianBlur(outline, (0, 0), 0.7)[..., None]
    dx, dy = int(rng.integers(-cw // 2, cw // 2 + 1)), int(rng.integers(-ch // 2, ch // 2 + 1))
    texture = np.roll(canvas, (dy, dx), axis=(0, 1))
    canvas[:] = canvas * (1 - mask) + texture * mask


def _degrade(canvas: np.ndarray, rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """Camera effects on the whole frame: motion blur, defocus, sensor noise, then JPEG compression."""
    if rng.random() < cfg.motion_blur_probability:
        length = _uniform(rng, cfg.motion_blur_px)
        if length >= 1.0:
            size = math.ceil(length) | 1
            kernel = np.zeros((size, size), np.float32)
            c = size // 2
            angle = rng.uniform(0, math.pi)
            dx, dy = math.cos(angle) * length / 2, math.sin(angle) * length / 2
            cv2.line(
                kernel, (round(c - dx), round(c - dy)), (round(c + dx), round(c + dy)), 1.0, 1, cv2.LINE_AA
            )
            canvas = cv2.filter2D(canvas, -1, kernel / kernel.sum(), borderType=cv2.BORDER_REFLECT)
    sigma = _uniform(rng, cfg.defocus_sigma_px)
    if sigma > 0.3:
        canvas = cv2.GaussianBlur(canvas, (0, 0), sigma)
    noisy = canvas * 255.0 + rng.normal(0.0, _uniform(rng, cfg.noise_sigma), size=canvas.shape)
    image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    quality = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
    ok, encoded = cv2.imencode(
        ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    decoded = cv2.imdecode(encoded, cv2.IMREAD_COLOR) if ok else None
    if decoded is None:  # pragma: no cover - OpenCV always encodes a valid uint8 array
        return image
    return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)


def _overlaps(box: BoxXyxy, others: Sequence[BoxXyxy], margin_px: float) -> bool:
    x1, y1, x2, y2 = box
    return any(
        x1 - margin_px < ox2 and ox1 < x2 + margin_px and y1 - margin_px < oy2 and oy1 < y2 + margin_px
        for ox1, oy1, ox2, oy2 in others
    )


def _crop_background(
    background: Background, rng: np.random.Generator, cfg: SynthConfig
) -> tuple[np.ndarray, list[BoxXyxy]]:
    """A random square crop of the background, resampled to the canvas size, with its keep-clear boxes."""
    h, w = background.rgb.shape[:2]
    side = min(h, w, round(cfg.canvas_px / _uniform(rng, cfg.background_zoom)))
    x0 = int(rng.integers(0, w - side + 1))
    y0 = int(rng.integers(0, h - side + 1))
    crop = background.rgb[y0 : y0 + side, x0 : x0 + side]
    f = cfg.canvas_px / side
    image = cv2.resize(
        crop, (cfg.canvas_px, cfg.canvas_px), interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR
    )
    clear = [
        (round((x1 - x0) * f), round((y1 - y0) * f), round((x2 - x0) * f), round((y2 - y0) * f))
        for x1, y1, x2, y2 in background.keep_clear
    ]
    return image, clear


def _is_plate(template: Template) -> bool:
    """Plates (Zusatzzeichen) are wider than tall; main signs are round or square."""
    h, w = template.rgba.shape[:2]
    return w > 1.15 * h


@dataclass
class _Scene:
    canvas: np.ndarray
    keep_clear: list[BoxXyxy]
    placements: list[Placement] = field(default_factory=list)


def _place_group(
    scene: _Scene,
    group: Sequence[tuple[Template, bool]],
    rng: np.random.Generator,
    cfg: SynthConfig,
    attempts: int = 30,
) -> bool:
    """Stack signs on one pole (top first) where they cover nothing that must stay visible.

    A group with a labelled sign is placed wholly inside the image: a sign cut by the edge is neither a
    clean example nor a fair negative. Unlabelled groups may hang over the edge.
    """
    ch, cw = scene.canvas.shape[:2]
    width = min(_log_uniform(rng, cfg.sign_width_px), 0.8 * cw)
    warped = [(t, lab, warp_sign(t, width * rng.uniform(0.92, 1.08), rng, cfg)) for t, lab in group]
    gap = max(1, round(0.04 * width))
    total_h = sum(p.shape[0] for _, _, p in warped) + gap * (len(warped) - 1)
    max_w = max(p.shape[1] for _, _, p in warped)
    overhang = 0 if any(lab for _, lab, _ in warped) else max_w // 3
    if total_h > ch or max_w > cw:
        return False
    occupied = scene.keep_clear + [p.box_xyxy for p in scene.placements]
    for _ in range(attempts):
        x = int(rng.integers(-overhang, cw - max_w + overhang + 1))
        y = int(rng.integers(-overhang, ch - total_h + overhang + 1))
        if not _overlaps((x, y, x + max_w, y + total_h), occupied, 0.1 * width):
            break
    else:
        return False
    if rng.random() < cfg.pole_probability:
        _draw_pole(scene.canvas, x + max_w / 2, y + total_h / 2, max(1.5, 0.07 * width), rng)
    top = y
    for template, labelled, premult in warped:
        box = _paste(scene.canvas, premult, x + (max_w - premult.shape[1]) // 2, top)
        top += premult.shape[0] + gap
        if box is None:
            continue
        if labelled and rng.random() < cfg.occlusion_probability:
            _occlude(scene.canvas, box, rng, cfg)
        scene.placements.append(Placement(template.code, box, labelled))
    return True


def _group(sign: Template, companion: Template | None, target_codes: set[str]) -> list[tuple[Template, bool]]:
    """The sign and its companion in mounting order: a plate hangs below its main sign."""
    if companion is None or _is_plate(companion) == _is_plate(sign):
        return [(sign, True)]
    pair = [(sign, True), (companion, companion.code in target_codes)]
    return pair[::-1] if _is_plate(sign) else pair


def compose(
    background: Background,
    signs: Sequence[Template],
    rng: np.random.Generator,
    cfg: SynthConfig,
    companions: Sequence[Template] = (),
    distractors: Sequence[Template] = (),
    crop: bool = True,
) -> SynthImage:
    """One synthetic image showing each of ``signs`` (labelled), with random context and camera effects.

    ``companions`` are signs that may be mounted with a sign on the same pole, ``distractors`` other signs
    that may stand elsewhere in the image; both stay unlabelled unless they are also among the target
    codes of ``signs``. With ``crop`` the image is a ``canvas_px`` square cut from the background, else the
    whole background.
    """
    if crop:
        image, clear = _crop_background(background, rng, cfg)
    else:
        image, clear = background.rgb, list(background.keep_clear)
    scene = _Scene(image.astype(np.float32) / 255.0, clear)
    target_codes = {s.code for s in signs}
    for sign in signs:
        companion = None
        if companions and rng.random() < cfg.companion_probability:
            companion = companions[int(rng.integers(len(companions)))]
        if not _place_group(scene, _group(sign, companion, target_codes), rng, cfg):
            log.debug("no free place for %s on %s", sign.code, background.source)
    if distractors and rng.random() < cfg.distractor_probability:
        other = distractors[int(rng.integers(len(distractors)))]
        _place_group(scene, [(other, False)], rng, cfg)
    return SynthImage(_degrade(scene.canvas, rng, cfg), tuple(scene.placements))


def example_rng(seed: int, *key: int) -> np.random.Generator:
    """The generator of one example, keyed e.g. by (class, index): independent of the other examples."""
    return np.random.default_rng([seed, *key])


def _code_key(code: str) -> int:
    return zlib.crc32(code.encode("utf-8"))


def synthesize(
    templates: Sequence[Template],
    backgrounds: Sequence[Background],
    n_per_class: int,
    seed: int,
    cfg: SynthConfig | None = None,
    distractors: Sequence[Template] = (),
) -> Iterator[SynthImage]:
    """``n_per_class`` single-sign training images per class, alternating the templates of each class.

    Companions (a plate under a main sign, a main sign over a plate) are drawn from ``distractors`` only,
    so each class gets ``n_per_class`` labelled examples (one fewer for each sign that found no free
    place on its background). Example k of a class depends only on (seed, class, k): the first 15
    examples of a 50-example set are the 15-example set.
    """
    cfg = cfg or SynthConfig()
    if not backgrounds:
        raise DatasetError("no background images to composite signs onto")
    by_code: dict[str, list[Template]] = {}
    for t in templates:
        by_code.setdefault(t.code, []).append(t)
    for code in sorted(by_code):
        variants = by_code[code]
        for k in range(n_per_class):
            rng = example_rng(seed, _code_key(code), k)
            background = backgrounds[int(rng.integers(len(backgrounds)))]
            yield compose(background, [variants[k % len(variants)]], rng, cfg, distractors, distractors)


def synthesize_scenes(
    templates: Sequence[Template],
    backgrounds: Sequence[Background],
    signs_per_image: tuple[int, int],
    seed: int,
    cfg: SynthConfig | None = None,
    distractors: Sequence[Template] = (),
) -> Iterator[SynthImage]:
    """Whole background frames, each with a few random signs: validation data that looks like a ride.

    Any target sign may be mounted with any other (so e.g. 267 over 1022-10 appears labelled twice), and
    every frame is used once, so the false positives per frame are measured on real street content.
    """
    cfg = cfg or SynthConfig()
    for i, background in enumerate(backgrounds):
        rng = example_rng(seed, i)
        k = int(rng.integers(signs_per_image[0], signs_per_image[1] + 1))
        chosen = [templates[int(j)] for j in rng.integers(len(templates), size=k)]
        yield compose(background, chosen, rng, cfg, [*templates, *distractors], distractors, crop=False)


def write_box_dataset(
    images: Iterator[SynthImage] | Sequence[SynthImage],
    out_dir: Path,
    prefix: str = "synth",
    unlabelled_as: str | None = None,
) -> Path:
    """Write images as ``out_dir/images/*.png`` and their labelled boxes as ``out_dir/boxes.csv``.

    ``unlabelled_as`` (e.g. ``other``) also lists the distractor signs, under that class. Image paths in
    the CSV are relative to ``out_dir``; the CSV is written last, under a temporary name then renamed, so
    an interrupted run leaves no box file that names missing images.
    """
    image_dir = out_dir / "images"
    image_dir.mkdir(parents=True, exist_ok=True)
    rows: list[tuple[object, ...]] = []
    for i, synth in enumerate(images):
        name = f"images/{prefix}-{i:06d}.png"
        if not cv2.imwrite(str(out_dir / name), cv2.cvtColor(synth.rgb, cv2.COLOR_RGB2BGR)):
            raise DatasetError(f"cannot write {out_dir / name}; check the folder is writable")
        for p in synth.placements:
            if p.labelled or unlabelled_as is not None:
                rows.append((name, *p.box_xyxy, p.code if p.labelled else unlabelled_as))
    csv_path = out_dir / "boxes.csv"
    with atomic_path(csv_path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(BOX_COLUMNS)
        writer.writerows(rows)
    log.info("wrote %d boxes in %s", len(rows), csv_path)
    return csv_path
