"""The simulator's own sign drawings: one per catalogue class, the right size, shape and colours; faces
of other catalogues from their templates or a generic shape and colour."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from geosigns.catalogue import SignClass, load_catalogue
from geosigns.errors import GeosignsError
from geosigns.simulate.drawings import (
    BLUE,
    RED,
    WHITE,
    draw_generic,
    draw_sign,
    draw_sign_back,
    drawable_codes,
    outline_mask,
    sign_face,
)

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


# --- faces of any catalogue ------------------------------------------------------------------------


def test_a_code_with_a_drawing_gets_the_drawing() -> None:
    sign = CATALOGUE["DE:267"]
    assert sign_face(sign) is draw_sign(sign)


def test_a_template_png_is_scaled_to_the_sign(tmp_path: Path) -> None:
    png = np.zeros((90, 120, 4), np.uint8)  # BGRA: a green face, transparent on the left third
    png[..., 1] = 200
    png[:, 40:, 3] = 255
    assert cv2.imwrite(str(tmp_path / "x.png"), png)
    sign = SignClass("FR:X1", "", 800.0, 600.0, shape="rectangle", template="x.png")
    face = sign_face(sign, tmp_path)
    assert face.shape == (600, 800, 4) and not face.flags.writeable
    assert face[300, 600].tolist() == [0, 200, 0, 255]
    assert face[300, 100, 3] == 0  # the template's own alpha, not the outline's


def test_a_template_without_alpha_takes_the_outline(tmp_path: Path) -> None:
    assert cv2.imwrite(str(tmp_path / "r.jpg"), np.full((64, 64, 3), (0, 0, 220), np.uint8))
    sign = SignClass("NL:C1", "", 600.0, 600.0, shape="round", template=str(tmp_path / "r.jpg"))
    face = sign_face(sign)
    assert face[300, 300, 3] == 255 and face[5, 5, 3] == 0
    assert face[300, 300, 2] > 180


def test_a_missing_template_falls_back_to_the_generic_face(caplog: pytest.LogCaptureFixture) -> None:
    sign = SignClass("NL:X9", "", 600.0, 600.0, template="NL_X9.svg", colour="yellow")
    with caplog.at_level("WARNING"):
        face = sign_face(sign, Path("/nonexistent"))
    assert "NL_X9.svg" in caplog.text
    assert np.array_equal(face, draw_generic(sign))


@pytest.mark.parametrize("shape", ["round", "triangle", "octagon", "square", "plate"])
def test_generic_face_has_the_shape_and_colours(shape: str) -> None:
    sign = SignClass("NL:G11", "", 600.0, 600.0, shape=shape, colour="blue", border="#ffffff")
    face = draw_generic(sign)
    assert face.shape == (600, 600, 4)
    assert np.array_equal(face[..., 3], outline_mask(sign))
    assert _share(face, BLUE) > 0.5 and _share(face, (255, 255, 255)) > 0.08  # face and rim (+ code)
    opaque = (face[..., 3] > 0).mean()
    expected = {"round": np.pi / 4, "triangle": 0.5, "octagon": 1 - 2 * (1 - 1 / np.sqrt(2)) ** 2 / 1}
    assert opaque == pytest.approx(expected.get(shape, 1.0), abs=0.02)


def test_generic_face_defaults_to_black_on_white() -> None:
    face = draw_generic(SignClass("17", "", 600.0, 450.0, shape="plate"))
    assert _share(face, WHITE) > 0.6 and face[2, 300, :3].max() < 60  # black rim at the top edge
