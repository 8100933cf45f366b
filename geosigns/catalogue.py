"""The sign catalogue: which classes exist and what each means on the map.

The catalogue is data (``data/signs-de.toml``); a model file embeds the catalogue it was trained
with, so a shared model carries its own class list. Codes look like ``DE:240``; a catalogue may also
use bare codes (the GTSDB-10 benchmark uses GTSRB ids such as ``17``).
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from geosigns.errors import GeosignsError

_SHAPES = {"round", "square", "rectangle", "plate", "triangle", "octagon"}
_KINDS = {"main", "plate"}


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

    @property
    def width_m(self) -> float:
        return self.width_mm / 1000.0

    @property
    def osm_value(self) -> str:
        """The value for OSM's traffic_sign=* (the code itself, e.g. ``DE:240``)."""
        return self.code


@dataclass(frozen=True)
class Catalogue:
    signs: tuple[SignClass, ...] = field(default_factory=tuple)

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
        """Plain JSON-able rows, as embedded in model files."""
        return [
            {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(s).items()} for s in self.signs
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
                )
            except (KeyError, TypeError, ValueError) as exc:
                raise GeosignsError(
                    f"{source}: sign #{i + 1} is malformed ({exc}); each sign needs code and width_mm"
                ) from exc
            if sign.width_mm <= 0 or sign.height_mm <= 0:
                raise GeosignsError(f"{source}: {code} needs a positive width_mm/height_mm")
            if sign.shape not in _SHAPES:
                raise GeosignsError(
                    f"{source}: {code} has shape {sign.shape!r}; use one of {sorted(_SHAPES)}"
                )
            if sign.kind not in _KINDS:
                raise GeosignsError(f"{source}: {code} has kind {sign.kind!r}; use one of {sorted(_KINDS)}")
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
    return Catalogue.from_records(rows, source=source)
