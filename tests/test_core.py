from pathlib import Path

import pytest
from click.testing import CliRunner

from geosigns.catalogue import Catalogue, load_catalogue
from geosigns.cli import cli
from geosigns.config import Config
from geosigns.errors import GeosignsError, OutputExistsError
from geosigns.store import TourStore


def test_builtin_catalogue_has_the_cyclist_classes() -> None:
    cat = load_catalogue()
    assert {"DE:237", "DE:240", "DE:244.1", "DE:1022-10"} <= set(cat.codes)
    assert cat["DE:240"].width_m == pytest.approx(0.6)
    assert "DE:237" in cat["DE:244.1"].parts


def test_catalogue_rejects_unknown_parts_and_bad_rows() -> None:
    with pytest.raises(GeosignsError, match="unknown part"):
        Catalogue.from_records([{"code": "A", "width_mm": 600, "parts": ["B"]}])
    with pytest.raises(GeosignsError, match="malformed"):
        Catalogue.from_records([{"code": "A"}])


def test_config_overlay_rejects_typos() -> None:
    cfg = Config().overlay({"filter": {"bump_k": 3.0}})
    assert cfg.filter.bump_k == 3.0
    with pytest.raises(GeosignsError, match="bump_kk"):
        Config().overlay({"filter": {"bump_kk": 3.0}})


def test_store_never_overwrites_silently(tmp_path: Path) -> None:
    store = TourStore(tmp_path, tmp_path / "out")
    store.write_text("a.txt", "1")
    with pytest.raises(OutputExistsError, match="--force"):
        store.check_writable("a.txt")
    assert TourStore(tmp_path, tmp_path / "out", force=True).check_writable("a.txt").exists()


def test_store_atomic_write_leaves_nothing_on_failure(tmp_path: Path) -> None:
    store = TourStore(tmp_path, tmp_path / "out")
    with pytest.raises(RuntimeError), store.atomic_path("b.txt") as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert list((tmp_path / "out").iterdir()) == []


def test_cli_version() -> None:
    result = CliRunner().invoke(cli, ["--version"])
    assert result.exit_code == 0 and "geosigns" in result.output
