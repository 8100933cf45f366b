"""The sign catalogue: which classes exist and what each means on the map.

The catalogue is data (``data/signs-de.toml``); a model file embeds the catalogue it was trained
with, so a shared model carries its own class list. Codes look like ``DE:240``; a catalogue may also
use bare codes (the GTSDB-10 benchmark uses GTSRB ids such as ``17``).

Besides the classes, a catalogue file may say which tags a sign implies for the way it governs
(``[[implies]]`` tables, from the OSM wiki): ``geosigns compare`` checks them against OSM.
"""

from __future__ import annotations

import tomllib
from collections.abc import Collection, Sequence
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from geosigns.errors import GeosignsError

_SHAPES = {"round", "square", "rectangle", "plate", "triangle", "octagon"}
_KINDS = {"main", "plate"}
_SIMULATOR_FIELDS = {"under", "colour", "border"}  # left out of model files where unset
# sign colours as they look on sign foil (RGB); a catalogue may also write "#rrggbb"
COLOURS: dict[str, tuple[int, int, int]] = {
    "white": (245, 245, 245),
    "black": (25, 25, 25),
    "red": (190, 20, 30),
    "blue": (20, 75, 140),
    "yellow": (245, 190, 0),
    "orange": (230, 110, 20),
    "green": (0, 125, 75),
    "brown": (115, 70, 40),
    "grey": (150, 150, 150),
}


def colour_rgb(value: str) -> tuple[int, int, int]:
    """A catalogue colour (a name of :data:`COLOURS` or ``#rrggbb``) as RGB; GeosignsError if neither."""
    text = value.strip().lower()
    if text in COLOURS:
        return COLOURS[text]
    if len(text) == 7 and text.startswith("#"):
        try:
            return int(text[1:3], 16), int(text[3:5], 16), int(text[5:7], 16)
        except ValueError:
            pass
    raise GeosignsError(f"colour {value!r}: use #rrggbb or one of {', '.join(COLOURS)}")


MIN_SIGN_MM, MAX_SIGN_MM = 50.0, 5000.0
"""Sizes a catalogue sign may have: from a small plate to a large gantry sign (NaN and inf fail too)."""


@dataclass(frozen=True)
class SignClass:
    code: str
    name: str
    width_mm: float
    height_mm: float
    shape: str = "round"
    kind: str = "main"
    tags: tuple[str, ...] = ()
    parts: tuple[str, ...] = ()
    template: str | None = None
    gtsrb_id: int | None = None
    under: tuple[str, ...] = ()  # plates: the main signs it is mounted under (empty: any)
    colour: str | None = None  # face and rim colour of a generic face (the simulator's fallback)
    border: str | None = None

    @property
    def width_m(self) -> float:
        return self.width_mm / 1000.0

    @property
    def aspect(self) -> float:
        """Width / height of the face."""
        return self.width_mm / self.height_mm

    @property
    def osm_value(self) -> str:
        """The value for OSM's traffic_sign=* (the code itself, e.g. ``DE:240``)."""
        return self.code


@dataclass(frozen=True)
class WayImplication:
    """One tag a sign (or a main sign with plates) implies for the way it governs, per the OSM wiki.

    ``implied_by``: tags that already say it (``highway=cycleway`` means ``bicycle=designated``), so a
    way carrying one of them does not lack the tag. ``highways``: the ``highway=*`` values of the ways
    the sign can govern (a cycleway sign governs a cycleway or path, not the carriageway beside it);
    empty: any highway.
    """

    sign: tuple[str, ...]
    key: str
    value: str
    implied_by: tuple[str, ...] = ()
    highways: tuple[str, ...] = ()
    source: str = ""

    @property
    def tag(self) -> str:
        return f"{self.key}={self.value}"


def join_codes(codes: Sequence[str]) -> str:
    """One post's codes as one traffic_sign value, the country prefix written once, on the first.

    ``("DE:239", "DE:1022-10")`` gives ``DE:239,1022-10``; a code with another prefix (or a catalogue
    of bare codes) keeps what it has. :func:`sign_codes` reads such a value back.
    """
    if not codes:
        return ""
    first, *rest = codes
    prefix = first.split(":", 1)[0] + ":" if ":" in first else ""
    return ",".join([first, *(c.removeprefix(prefix) for c in rest)])


def sign_codes(value: str) -> tuple[str, ...]:
    """The codes of a traffic_sign value, each with its country prefix.

    ``DE:239,1022-10`` (a main sign with its plate) and ``DE:239;DE:1022-10`` (OSM's list form) both
    give ``("DE:239", "DE:1022-10")``; a code without a prefix takes the one before it.
    """
    codes: list[str] = []
    prefix = ""
    for raw in str(value).replace(";", ",").split(","):
        code = raw.strip()
        if not code:
            continue
        if ":" in code:
            prefix = code.split(":", 1)[0] + ":"
        elif prefix:
            code = prefix + code
        codes.append(code)
    return tuple(codes)


def spelled_code(name: str, codes: Collection[str]) -> str | None:
    """The code of ``codes`` a class name in a file stands for: itself, or with its first ``_`` read as
    ``:`` (``DE_240``, as file and folder names spell ``DE:240``); None when neither is one."""
    name = name.strip()
    if name in codes:
        return name
    colon = name.replace("_", ":", 1)
    return colon if colon in codes else None


@dataclass(frozen=True)
class Catalogue:
    signs: tuple[SignClass, ...] = field(default_factory=tuple)
    implications: tuple[WayImplication, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        codes = [s.code for s in self.signs]
        dupes = sorted({c for c in codes if codes.count(c) > 1})
        if dupes:
            raise GeosignsError(f"sign catalogue lists {', '.join(dupes)} more than once; keep one row each")
        known = set(codes)
        for s in self.signs:
            missing = [p for p in s.parts if p not in known]
            if missing:
                raise GeosignsError(
                    f"sign catalogue: {s.code} names unknown part(s) {', '.join(missing)}; "
                    "add them or remove the parts"
                )
            wrong = [c for c in s.under if c not in known or self[c].kind != "main"]
            if wrong:
                raise GeosignsError(
                    f"sign catalogue: {s.code} is to hang under {', '.join(wrong)}, which is not a main sign "
                    "of the catalogue"
                )

    def implied_way_tags(self, value: str) -> tuple[WayImplication, ...]:
        """The way tags a sign value implies; for each code, the rows of the most specific entry.

        An entry applies when all its codes are on the post; a code covered by a larger entry
        (``DE:267,1022-10`` → ``oneway:bicycle=no``) does not also use its own rows
        (``DE:1022-10`` → ``bicycle=yes``).
        """
        codes = set(sign_codes(value))
        entries = sorted({row.sign for row in self.implications if set(row.sign) <= codes}, key=len)
        chosen: dict[str, tuple[str, ...]] = {}
        for entry in entries:  # larger entries last: they take over their codes
            for code in entry:
                chosen[code] = entry
        used = set(chosen.values())
        return tuple(row for row in self.implications if row.sign in used)

    @property
    def codes(self) -> list[str]:
        return [s.code for s in self.signs]

    def __len__(self) -> int:
        return len(self.signs)

    def __contains__(self, code: object) -> bool:
        return any(s.code == code for s in self.signs)

    def __getitem__(self, code: str) -> SignClass:
        for s in self.signs:
            if s.code == code:
                return s
        raise GeosignsError(f"sign class {code!r} is not in the catalogue (known: {', '.join(self.codes)})")

    def index(self, code: str) -> int:
        return self.codes.index(self[code].code)

    def to_records(self) -> list[dict[str, Any]]:
        """Plain JSON-able rows, as embedded in model files (the simulator's fields only where set)."""
        return [
            {
                k: (list(v) if isinstance(v, tuple) else v)
                for k, v in asdict(s).items()
                if v or k not in _SIMULATOR_FIELDS
            }
            for s in self.signs
        ]

    @classmethod
    def from_records(cls, rows: list[dict[str, Any]], source: str = "catalogue") -> Catalogue:
        signs = []
        for i, row in enumerate(rows):
            try:
                code = str(row["code"])
                sign = SignClass(
                    code=code,
                    name=str(row.get("name", "")),
                    width_mm=float(row["width_mm"]),
                    height_mm=float(row.get("height_mm", row["width_mm"])),
                    shape=str(row.get("shape", "round")),
                    kind=str(row.get("kind", "main")),
                    tags=tuple(str(t) for t in row.get("tags", ())),
                    parts=tuple(str(p) for p in row.get("parts", ())),
                    template=row.get("template"),
                    gtsrb_id=None if row.get("gtsrb_id") is None else int(row["gtsrb_id"]),
                    under=tuple(str(c) for c in row.get("under", ())),
                    colour=None if row.get("colour") is None else str(row["colour"]),
                    border=None if row.get("border") is None else str(row["border"]),
                )
            except (KeyError, TypeError, ValueError) as exc:
                raise GeosignsError(
                    f"{source}: sign #{i + 1} is malformed ({exc}); each sign needs code and width_mm"
                ) from exc
            if not code.strip():
                raise GeosignsError(
                    f"{source}: sign #{i + 1} has an empty code; give its OSM code, e.g. DE:240"
                )
            if not all(MIN_SIGN_MM <= size <= MAX_SIGN_MM for size in (sign.width_mm, sign.height_mm)):
                raise GeosignsError(
                    f"{source}: {code} needs width_mm/height_mm of a real sign, {MIN_SIGN_MM:g} to "
                    f"{MAX_SIGN_MM:g} mm, not {sign.width_mm:g} x {sign.height_mm:g}"
                )
            if sign.template is not None and not isinstance(sign.template, str):
                raise GeosignsError(
                    f"{source}: {code} has template {sign.template!r}; give a PNG's file name"
                )
            if sign.shape not in _SHAPES:
                raise GeosignsError(
                    f"{source}: {code} has shape {sign.shape!r}; use one of {sorted(_SHAPES)}"
                )
            if sign.kind not in _KINDS:
                raise GeosignsError(f"{source}: {code} has kind {sign.kind!r}; use one of {sorted(_KINDS)}")
            if sign.under and sign.kind != "plate":
                raise GeosignsError(f"{source}: {code} is a main sign; only plates are mounted under others")
            for colour in (sign.colour, sign.border):
                if colour is not None:
                    try:
                        colour_rgb(colour)
                    except GeosignsError as exc:
                        raise GeosignsError(f"{source}: {code}: {exc}") from None
            signs.append(sign)
        return cls(tuple(signs))


def load_catalogue(path: Path | None = None) -> Catalogue:
    """Read a catalogue TOML file; without a path, the German catalogue shipped with geosigns."""
    if path is None:
        text = resources.files("geosigns").joinpath("data/signs-de.toml").read_text(encoding="utf-8")
        source = "built-in catalogue"
    else:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise GeosignsError(f"cannot read sign catalogue {path}: {exc.strerror}") from exc
        source = str(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise GeosignsError(f"{source} is not valid TOML: {exc}") from exc
    rows = data.get("sign")
    if not isinstance(rows, list) or not rows:
        raise GeosignsError(
            f"{source} has no [[sign]] tables; see geosigns/data/signs-de.toml for the format"
        )
    catalogue = Catalogue.from_records(rows, source=source)
    implications = _implications(data.get("implies", []), catalogue, source)
    return Catalogue(catalogue.signs, implications)


def _implications(rows: object, catalogue: Catalogue, source: str) -> tuple[WayImplication, ...]:
    """Parse the ``[[implies]]`` tables: sign, tag = "key=value", optional implied_by, highways, source."""
    if not isinstance(rows, list):
        raise GeosignsError(f"{source}: 'implies' must be a list of [[implies]] tables")
    out = []
    for i, row in enumerate(rows):
        where = f"{source}: [[implies]] #{i + 1}"
        try:
            sign = sign_codes(str(row["sign"]))
            key, sep, value = str(row["tag"]).partition("=")
            implied_by = tuple(str(t) for t in row.get("implied_by", ()))
            highways = tuple(str(h) for h in row.get("highways", ()))
            wiki = str(row.get("source", ""))
        except (KeyError, TypeError, AttributeError) as exc:
            raise GeosignsError(f"{where} is malformed ({exc}); it needs sign and tag") from exc
        if not sep or not key.strip() or not value.strip():
            raise GeosignsError(f"{where}: tag {row['tag']!r} must read key=value")
        unknown = [c for c in sign if c not in catalogue]
        if not sign or unknown:
            raise GeosignsError(f"{where}: sign {row['sign']!r} names codes not in the catalogue")
        if any("=" not in t for t in implied_by):
            raise GeosignsError(f"{where}: implied_by entries must read key=value")
        out.append(WayImplication(sign, key.strip(), value.strip(), implied_by, highways, wiki))
    return tuple(out)
