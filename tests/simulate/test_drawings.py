"""The simulator's own sign drawings: one per catalogue class, the right size, shape and colours."""

from __future__ import annotations

import numpy as np
import pytest

from geosigns.catalogue import SignClass, load_catalogue
from geosigns.errors import GeosignsError
from geosigns.simulate.drawings import BLUE, RED, WHITE, draw_sign, draw_sign_back, drawable_codes

CATALOGUE = load_catalogue()


def _share(face: np.ndarray, colour: tuple[int, int, int], tol: int = 40) -> float:
    """Fraction of the opaque pixels within ``tol`` of ``colour`` (per channel)."""
    opaque = face[..., 3] == 255
    close = (np.abs(face[..., :3].astype(int) - colour) <= tol).all(axis=2)
    return float((close & opaque).sum() / opaque.sum())


def test_every_catalogue_sign_has_a_drawing() -> None:
    assert set(CATALOGUE.codes) <= set(drawable_codes())


@pytest.mark.parametrize("code", CATALOGUE.codes)
def test_face_has_the_catalogue_size_and_outline(code: str) -> None:
    sign = CATALOGUE[code]
    face = draw_sign(sign)
    assert face.shape == (round(sign.height_mm), round(sign.width_mm), 4)
    alpha = face[..., 3]
    assert alpha[face.shape[0] // 2, face.shape[1] // 2] == 255
    if sign.shape == "round":  # the corners of a disc's square are transparent
        assert alpha[0, 0] == 0 and alpha[-1, -1] == 0
        assert alpha.mean() / 255 == pytest.approx(np.pi / 4, abs=0.01)
    else:
        assert (alpha == 255).all()
    assert not face.flags.writeable  # cached: callers must copy before changing it


@pytest.mark.parametrize(
    ("code", "colour", "low", "high"),
    [
        ("DE:237", BLUE, 0.65, 0.9),  # blue disc, white bicycle and rim
        ("DE:239", BLUE, 0.6, 0.9),
        ("DE:240", BLUE, 0.6, 0.9),
        ("DE:241-30", BLUE, 0.65, 0.92),
        ("DE:267", RED, 0.7, 0.9),  # red disc with a white bar
        ("DE:267", WHITE, 0.1, 0.3),
        ("DE:242.1", WHITE, 0.5, 0.85),  # white square, blue disc inside
        ("DE:244.1", BLUE, 0.15, 0.4),
        ("DE:1022-10", WHITE, 0.7, 0.95),  # white plates with black pictograms
        ("DE:1000-32", WHITE, 0.7, 0.95),
    ],
)
def test_face_colours_follow_the_real_sign(
    code: str, colour: tuple[int, int, int], low: float, high: float
) -> None:
    assert low <= _share(draw_sign(CATALOGUE[code]), colour) <= high


def test_241_variants_swap_their_halves() -> None:
    """241-30 has the cycle track on the left, 241-31 on the right; the pictograms keep their shape."""

    def white_share(code: str, half: slice) -> float:
        face = draw_sign(CATALOGUE[code])
        return _share(face[:, half], WHITE)

    left, right = slice(0, 300), slice(300, 600)
    assert white_share("DE:241-30", left) == pytest.approx(white_share("DE:241-31", right), abs=0.01)
    assert white_share("DE:241-30", right) == pytest.approx(white_share("DE:241-31", left), abs=0.01)
    assert abs(white_share("DE:241-30", left) - white_share("DE:241-30", right)) > 0.02


def test_back_is_plain_grey_with_the_same_outline() -> None:
    sign = CATALOGUE["DE:240"]
    back = draw_sign_back(sign)
    assert (back[..., 3] == draw_sign(sign)[..., 3]).all()
    assert len(np.unique(back[..., :3][back[..., 3] == 255])) == 1


def test_unknown_sign_is_a_clear_error() -> None:
    with pytest.raises(GeosignsError, match="no drawing for sign DE:999"):
        draw_sign(SignClass(code="DE:999", name="x", width_mm=600, height_mm=600))
