"""The project's own drawings of the catalogue signs, made from OpenCV primitives.

The simulator needs sign faces to paint into synthetic frames, and the repository may not ship copies
of the official drawings. These are redrawn by hand from the published layouts (blue discs with a
white rim and white pictograms, the red 267 with its bar, white squares and plates with a black rim),
close enough in colour and layout for a detector trained on the official templates to find them.

A face is drawn at 1 px per mm of the real sign (600 mm wide = 600 px) as BGRA: alpha is 255 on the
face and 0 outside its outline (the corners of round signs). Pictograms are laid out in a 512-unit
frame (the sign's diameter = 512 units, origin at the centre), scaled to where they appear.

:func:`sign_face` is what the simulator paints for any catalogue entry, so that another country's
catalogue simulates without code changes: the drawing here where there is one for the code, else the
template image the entry names (PNG/JPEG, relative to the catalogue file), else a generic face from
the entry's shape, ``colour`` and ``border`` with the code written on it.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from geosigns.catalogue import SignClass, colour_rgb
from geosigns.errors import GeosignsError

log = logging.getLogger(__name__)

Colour = tuple[int, int, int]
Point = tuple[float, float]

# BGR; traffic blue RAL 5017, traffic red RAL 3020 as they look on sign foil
BLUE: Colour = (140, 75, 20)
RED: Colour = (30, 20, 190)
WHITE: Colour = (245, 245, 245)
BLACK: Colour = (25, 25, 25)
BACK_GREY: Colour = (150, 150, 150)

_AA = cv2.LINE_AA


# --- pictograms (512-unit frame, y down, centred on the pictogram) ---------------------------------

_BIKE_WHEELS = ((-117.0, 39.0), (118.0, 39.0))  # front (left: the bike rides to the left), rear
_BIKE_WHEEL_R = 68.0
_BIKE_LINES: tuple[tuple[Point, ...], ...] = (
    ((-72.0, -111.0), (-117.0, 39.0)),  # fork to the front hub
    ((-80.0, -56.0), (11.0, 56.0), (118.0, 39.0)),  # down tube, chain stay
    ((-80.0, -56.0), (70.0, -56.0), (118.0, 39.0)),  # top tube, seat stay
    ((68.0, -96.0), (11.0, 56.0)),  # seat tube
    ((-80.0, -106.0), (-70.0, -108.0), (-38.0, -108.0)),  # handlebar
)
_BIKE_SADDLE = ((31.0, -99.0), (93.0, -99.0))
_BIKE_STROKE = 15.0


def _pt(centre: Point, scale: float, p: Point, mirror: bool = False) -> tuple[int, int]:
    x = -p[0] if mirror else p[0]
    return round(centre[0] + scale * x), round(centre[1] + scale * p[1])


def draw_bicycle(img: np.ndarray, centre: Point, scale: float, colour: Colour, mirror: bool = False) -> None:
    """The cyclist pictogram of DE 237; ``scale`` = px per 512-unit (1.0 ≈ 445 px wide)."""
    t = max(1, round(_BIKE_STROKE * scale))
    for wc in _BIKE_WHEELS:
        cv2.circle(img, _pt(centre, scale, wc, mirror), round(_BIKE_WHEEL_R * scale), colour, t, _AA)
    for line in _BIKE_LINES:
        pts = np.array([_pt(centre, scale, p, mirror) for p in line], np.int32)
        cv2.polylines(img, [pts], False, colour, t, _AA)
    a, b = (_pt(centre, scale, p, mirror) for p in _BIKE_SADDLE)
    cv2.line(img, a, b, colour, max(1, round(13 * scale)), _AA)


def _figure(
    img: np.ndarray, centre: Point, scale: float, colour: Colour, mirror: bool, parts: dict[str, object]
) -> None:
    """One stick figure of the pedestrian pictogram, from head circle, polygons and bars."""
    head = parts["head"]
    assert isinstance(head, tuple)
    cv2.circle(img, _pt(centre, scale, head[0], mirror), round(head[1] * scale), colour, -1, _AA)
    for key in ("body", "dress"):
        poly = parts[key]
        assert isinstance(poly, tuple)
        pts = np.array([_pt(centre, scale, p, mirror) for p in poly], np.int32)
        cv2.fillPoly(img, [pts], colour, _AA)
    bars = parts["bars"]
    assert isinstance(bars, tuple)
    for (a, b), width in bars:
        cv2.line(
            img,
            _pt(centre, scale, a, mirror),
            _pt(centre, scale, b, mirror),
            colour,
            round(width * scale),
            _AA,
        )


_WOMAN: dict[str, object] = {
    "head": ((-63.0, -158.0), 30.0),
    "body": (
        (-100.0, -95.0),
        (-85.0, -110.0),
        (-35.0, -110.0),
        (-20.0, -95.0),
        (-30.0, -12.0),
        (-90.0, -12.0),
    ),
    "dress": ((-95.0, -15.0), (-30.0, -15.0), (13.0, 73.0), (-135.0, 73.0)),
    "bars": (
        (((-76.0, 75.0), (-76.0, 162.0)), 22.0),
        (((-48.0, 75.0), (-48.0, 182.0)), 22.0),
        (((-28.0, -95.0), (7.0, -12.0)), 20.0),  # arm to the child's hand
    ),
}
_CHILD: dict[str, object] = {
    "head": ((65.0, -13.0), 25.0),
    "body": ((42.0, 25.0), (50.0, 17.0), (85.0, 17.0), (93.0, 25.0), (100.0, 118.0), (38.0, 118.0)),
    "dress": ((42.0, 25.0), (93.0, 25.0), (98.0, 118.0), (40.0, 118.0)),
    "bars": (
        (((53.0, 118.0), (53.0, 180.0)), 17.0),
        (((83.0, 118.0), (85.0, 175.0)), 17.0),
        (((45.0, 32.0), (9.0, -10.0)), 15.0),  # arm up to the woman's hand
        (((92.0, 32.0), (128.0, 88.0)), 15.0),
    ),
}


def draw_pedestrians(
    img: np.ndarray, centre: Point, scale: float, colour: Colour, mirror: bool = False
) -> None:
    """The woman-and-child pictogram of DE 239; ``scale`` = px per 512-unit (1.0 ≈ 375 px tall)."""
    _figure(img, centre, scale, colour, mirror, _WOMAN)
    _figure(img, centre, scale, colour, mirror, _CHILD)


def draw_arrow(img: np.ndarray, start: Point, end: Point, colour: Colour, thickness: int) -> None:
    """A straight arrow with an open two-stroke head, as on plate 1000-32."""
    p, q = np.array(start, float), np.array(end, float)
    d = (q - p) / np.linalg.norm(q - p)
    n = np.array([-d[1], d[0]])
    head = 0.22 * np.linalg.norm(q - p)
    cv2.line(img, tuple(np.round(p).astype(int)), tuple(np.round(q).astype(int)), colour, thickness, _AA)
    for side in (1, -1):
        tip = q - d * head + n * side * head * 0.75
        cv2.line(
            img, tuple(np.round(q).astype(int)), tuple(np.round(tip).astype(int)), colour, thickness, _AA
        )


def draw_text(
    img: np.ndarray,
    text: str,
    centre: Point,
    height_px: float,
    colour: Colour,
    max_width_px: float | None = None,
) -> None:
    """Centred sans-serif text ``height_px`` tall (Hershey simplex font), narrowed to ``max_width_px``."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    (w0, h0), _ = cv2.getTextSize(text, font, 1.0, 1)
    size = height_px / h0 if max_width_px is None else min(height_px / h0, max_width_px / w0)
    thickness = max(1, round(size * 2.2))
    (w, h), _ = cv2.getTextSize(text, font, size, thickness)
    org = (round(centre[0] - w / 2), round(centre[1] + h / 2))
    cv2.putText(img, text, org, font, size, colour, thickness, _AA)


def _rounded_rect(img: np.ndarray, inset_px: float, radius_px: float, colour: Colour) -> None:
    h, w = img.shape[:2]
    x0, y0, x1, y1 = round(inset_px), round(inset_px), round(w - 1 - inset_px), round(h - 1 - inset_px)
    r = round(radius_px)
    cv2.rectangle(img, (x0 + r, y0), (x1 - r, y1), colour, -1)
    cv2.rectangle(img, (x0, y0 + r), (x1, y1 - r), colour, -1)
    for cx, cy in ((x0 + r, y0 + r), (x1 - r, y0 + r), (x0 + r, y1 - r), (x1 - r, y1 - r)):
        cv2.circle(img, (cx, cy), r, colour, -1, _AA)


# --- sign faces (canvas in mm; painters draw on a BGR canvas of the sign's size) --------------------

Painter = Callable[[np.ndarray], None]


def _disc(img: np.ndarray, fill: Colour, rim_mm: float) -> tuple[Point, float]:
    h, w = img.shape[:2]
    c = (w / 2, h / 2)
    r = min(w, h) / 2
    cv2.circle(img, (round(c[0]), round(c[1])), round(r), WHITE, -1, _AA)
    cv2.circle(img, (round(c[0]), round(c[1])), round(r - rim_mm), fill, -1, _AA)
    return c, r


def _white_board(img: np.ndarray) -> None:
    """White square/plate with the black rounded rim of German Zusatzzeichen and 242/244 signs."""
    w = img.shape[1]
    img[:] = WHITE
    _rounded_rect(img, 0.012 * w, 0.05 * w, BLACK)
    _rounded_rect(img, 0.037 * w, 0.03 * w, WHITE)


def _paint_237(img: np.ndarray) -> None:
    c, r = _disc(img, BLUE, 12)
    draw_bicycle(img, c, 2 * r / 512, WHITE)


def _paint_239(img: np.ndarray) -> None:
    c, r = _disc(img, BLUE, 12)
    draw_pedestrians(img, c, 2 * r / 512, WHITE)


def _paint_240(img: np.ndarray) -> None:
    c, r = _disc(img, BLUE, 12)
    s = 2 * r / 512
    draw_pedestrians(img, (c[0], c[1] - 112 * s), 0.54 * s, WHITE)
    cv2.line(
        img, (round(c[0] - 216 * s), round(c[1])), (round(c[0] + 216 * s), round(c[1])), WHITE, round(9 * s)
    )
    draw_bicycle(img, (c[0], c[1] + 118 * s), 0.66 * s, WHITE)


def _paint_241(img: np.ndarray, bicycle_left: bool) -> None:
    c, r = _disc(img, BLUE, 12)
    s = 2 * r / 512
    cv2.line(
        img, (round(c[0]), round(c[1] - 222 * s)), (round(c[0]), round(c[1] + 222 * s)), WHITE, round(7 * s)
    )
    side = -1 if bicycle_left else 1
    draw_bicycle(img, (c[0] + side * 122 * s, c[1] + 10 * s), 0.48 * s, WHITE)
    draw_pedestrians(img, (c[0] - side * 118 * s, c[1]), 0.55 * s, WHITE)


def _paint_242_1(img: np.ndarray) -> None:
    _white_board(img)
    w = img.shape[1]
    c, r = (w / 2, 0.43 * w), 0.30 * w
    cv2.circle(img, (round(c[0]), round(c[1])), round(r), BLUE, -1, _AA)
    draw_pedestrians(img, c, 2.2 * r / 512, WHITE)
    draw_text(img, "ZONE", (w / 2, 0.83 * w), 0.135 * w, BLACK)


def _paint_244_1(img: np.ndarray) -> None:
    _white_board(img)
    w = img.shape[1]
    c, r = (w / 2, 0.41 * w), 0.31 * w
    cv2.circle(img, (round(c[0]), round(c[1])), round(r), BLUE, -1, _AA)
    draw_bicycle(img, c, 2.1 * r / 512, WHITE)
    draw_text(
        img, "Fahrradstrasse", (w / 2, 0.855 * w), 0.1 * w, BLACK, max_width_px=0.84 * w
    )  # Hershey has no ß


def _paint_267(img: np.ndarray) -> None:
    c, r = _disc(img, RED, 9)
    bw, bh = 0.86 * r, 0.15 * r
    cv2.rectangle(img, (round(c[0] - bw), round(c[1] - bh)), (round(c[0] + bw), round(c[1] + bh)), WHITE, -1)


def _paint_1000_32(img: np.ndarray) -> None:
    _white_board(img)
    w = img.shape[1]
    draw_bicycle(img, (w / 2, 0.25 * w), 0.87 * w / 600, BLACK)
    t = max(2, round(0.028 * w))
    draw_arrow(img, (0.69 * w, 0.50 * w), (0.30 * w, 0.50 * w), BLACK, t)
    draw_arrow(img, (0.31 * w, 0.60 * w), (0.70 * w, 0.60 * w), BLACK, t)


def _paint_1022_10(img: np.ndarray) -> None:
    _white_board(img)
    w = img.shape[1]
    draw_bicycle(img, (w / 2, 0.27 * w), 0.87 * w / 600, BLACK)
    draw_text(img, "frei", (w / 2, 0.58 * w), 0.135 * w, BLACK)


_PAINTERS: dict[str, Painter] = {
    "DE:237": _paint_237,
    "DE:239": _paint_239,
    "DE:240": _paint_240,
    "DE:241-30": functools.partial(_paint_241, bicycle_left=True),
    "DE:241-31": functools.partial(_paint_241, bicycle_left=False),
    "DE:242.1": _paint_242_1,
    "DE:244.1": _paint_244_1,
    "DE:267": _paint_267,
    "DE:1000-32": _paint_1000_32,
    "DE:1022-10": _paint_1022_10,
}


def drawable_codes() -> tuple[str, ...]:
    """The sign codes this module can draw."""
    return tuple(_PAINTERS)


_CUT = 1.0 / (2.0 + np.sqrt(2.0))  # where a regular octagon cuts the sides of its square
# outlines of the polygonal shapes in the face's unit square (x right, y down), clockwise from the top
POLYGONS: dict[str, tuple[Point, ...]] = {
    "triangle": ((0.5, 0.0), (1.0, 1.0), (0.0, 1.0)),
    "octagon": (
        (_CUT, 0.0),
        (1 - _CUT, 0.0),
        (1.0, _CUT),
        (1.0, 1 - _CUT),
        (1 - _CUT, 1.0),
        (_CUT, 1.0),
        (0.0, 1 - _CUT),
        (0.0, _CUT),
    ),
}


def outline_mask(sign: SignClass) -> np.ndarray:
    """255 on the sign's face, 0 outside (round signs are discs, triangles and octagons polygons, the
    others rectangles)."""
    w, h = round(sign.width_mm), round(sign.height_mm)
    mask = np.zeros((h, w), np.uint8)
    if sign.shape == "round":
        cv2.circle(mask, (w // 2, h // 2), min(w, h) // 2, 255, -1, _AA)
    elif sign.shape in POLYGONS:
        pts = (np.array(POLYGONS[sign.shape]) * [w, h] - 0.5) * 16  # 4 fractional bits
        cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 255, _AA, shift=4)
    else:
        mask[:] = 255
    return mask


@functools.lru_cache(maxsize=64)
def draw_sign(sign: SignClass) -> np.ndarray:
    """The face of ``sign`` as a read-only BGRA image at 1 px per mm."""
    painter = _PAINTERS.get(sign.code)
    if painter is None:
        raise GeosignsError(
            f"no drawing for sign {sign.code}; the simulator can draw {', '.join(drawable_codes())}"
        )
    w, h = round(sign.width_mm), round(sign.height_mm)
    bgr = np.zeros((h, w, 3), np.uint8)
    painter(bgr)
    face = np.dstack([bgr, outline_mask(sign)])
    face.flags.writeable = False
    return face


@functools.lru_cache(maxsize=64)
def sign_face(sign: SignClass, template_dir: Path | None = None) -> np.ndarray:
    """The face the simulator paints for ``sign``, read-only BGRA at 1 px per mm (see the module doc).

    ``template_dir``: the folder a relative ``template`` path starts from (the catalogue file's).
    """
    if sign.code in _PAINTERS:
        return draw_sign(sign)
    if sign.template:
        path = Path(sign.template)
        if not path.is_absolute() and template_dir is not None:
            path = template_dir / path
        face = _template_face(sign, path)
        if face is not None:
            return face
    return draw_generic(sign)


def _template_face(sign: SignClass, path: Path) -> np.ndarray | None:
    """The template image scaled to the sign's size; its alpha where it has one, else the outline."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
    if image is None:
        log.warning("%s: template %s is not a PNG/JPEG file here; painting a generic face", sign.code, path)
        return None
    if image.dtype == np.uint16:  # 16-bit PNG
        image = (image // 257).astype(np.uint8)
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGRA)
    elif image.shape[2] == 3:
        image = np.dstack([image, np.full(image.shape[:2], 255, np.uint8)])
    w, h = round(sign.width_mm), round(sign.height_mm)
    has_alpha = bool((image[..., 3] < 255).any())
    face = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
    if not has_alpha:
        face[..., 3] = outline_mask(sign)
    face.flags.writeable = False
    return face


def _bgr(colour: str | None, default: Colour) -> Colour:
    if colour is None:
        return default
    r, g, b = colour_rgb(colour)
    return b, g, r


@functools.lru_cache(maxsize=64)
def draw_generic(sign: SignClass) -> np.ndarray:
    """A face from catalogue data alone: the outline in ``border`` (default black) around ``colour``
    (default white), the code without its country prefix written across it in the border colour."""
    fill, border = _bgr(sign.colour, WHITE), _bgr(sign.border, BLACK)
    mask = outline_mask(sign)
    h, w = mask.shape
    rim = max(1, round(0.07 * min(w, h)))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rim + 1, 2 * rim + 1))
    inner = cv2.erode(mask, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)  # the rim runs inside
    share = inner[..., None].astype(np.float32) / 255.0
    bgr = (np.array(border, np.float32) * (1 - share) + np.array(fill, np.float32) * share).astype(np.uint8)
    text = sign.code.split(":", 1)[-1]
    ink = border if border != fill else (BLACK if sum(fill) > 3 * 128 else WHITE)
    if sign.shape == "triangle":  # its room is low and narrow
        draw_text(bgr, text, (w / 2, 0.68 * h), 0.16 * min(w, h), ink, max_width_px=0.36 * w)
    else:
        draw_text(bgr, text, (w / 2, 0.5 * h), 0.22 * min(w, h), ink, max_width_px=0.55 * w)
    face = np.dstack([bgr, mask])
    face.flags.writeable = False
    return face


@functools.lru_cache(maxsize=64)
def draw_sign_back(sign: SignClass) -> np.ndarray:
    """The grey metal back of ``sign`` (what a rider sees of signs meant for the other direction)."""
    w, h = round(sign.width_mm), round(sign.height_mm)
    bgr = np.full((h, w, 3), BACK_GREY, np.uint8)
    back = np.dstack([bgr, outline_mask(sign)])
    back.flags.writeable = False
    return back
