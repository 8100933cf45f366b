import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from geosigns import __version__
from geosigns.catalogue import Catalogue, load_catalogue
from geosigns.cli import cli
from geosigns.config import Config
from geosigns.dataset import TourDataset
from geosigns.errors import GeosignsError, OutputExistsError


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


def test_dataset_plan_reuses_redoes_or_refuses(tmp_path: Path) -> None:
    dataset = TourDataset(tmp_path, tmp_path / "out")
    assert dataset.plan("filter", "fp1", ("filter.csv",)).run  # nothing there yet
    dataset.write_text("filter.csv", "file,keep\n")
    assert dataset.plan("filter", "fp1", ("filter.csv",)).run  # leftovers of an unfinished run: redo
    dataset.write_report("filter", {"inputs": "fp1", "finished": True, "kept": 3})
    plan = dataset.plan("filter", "fp1", ("filter.csv",))
    assert not plan.run and plan.previous is not None and plan.previous["kept"] == 3
    with pytest.raises(OutputExistsError, match=r"other inputs.*--force"):
        dataset.plan("filter", "fp2", ("filter.csv",))
    assert TourDataset(tmp_path, tmp_path / "out", force=True).plan("filter", "fp2", ("filter.csv",)).run


def test_fingerprints_change_with_the_geosigns_version(monkeypatch: pytest.MonkeyPatch) -> None:
    import geosigns
    from geosigns.dataset import fingerprint

    before = fingerprint("detect", {"t_min": 0.2})
    assert fingerprint("detect", {"t_min": 0.2}) == before
    monkeypatch.setattr(geosigns, "__version__", "99.0")
    assert fingerprint("detect", {"t_min": 0.2}) != before


def test_dataset_without_output_folder_writes_nothing(tmp_path: Path) -> None:
    dataset = TourDataset(tmp_path, None)
    assert dataset.plan("filter", "fp", ("filter.csv",)).run
    dataset.save_filter(__import__("pandas").DataFrame({"file": ["a.jpg"], "keep": [True]}))
    assert dataset.write_report("filter", {"kept": 1}) == {"stage": "filter", "kept": 1}
    assert list(tmp_path.iterdir()) == []


def test_dataset_atomic_write_leaves_nothing_on_failure(tmp_path: Path) -> None:
    store = TourDataset(tmp_path, tmp_path / "out")
    with pytest.raises(RuntimeError), store.atomic_path("b.txt") as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert list((tmp_path / "out").iterdir()) == []


def test_cli_version() -> None:
    result = CliRunner().invoke(cli, ["--version"])
    assert result.exit_code == 0 and result.output == f"geosigns, version {__version__}\n"


@pytest.mark.parametrize(
    ("codes", "value"),
    [
        (("DE:239", "DE:1022-10"), "DE:239,1022-10"),
        (("DE:240",), "DE:240"),
        (("17", "DE:1022-10"), "17,DE:1022-10"),  # bare codes keep what they have
        (("DE:239", "AT:1"), "DE:239,AT:1"),
        ((), ""),
    ],
)
def test_post_codes_join_with_one_country_prefix(codes: tuple[str, ...], value: str) -> None:
    from geosigns.catalogue import join_codes, sign_codes

    assert join_codes(codes) == value
    if codes and all(":" in c for c in codes):
        assert sign_codes(value) == codes


def test_atomic_folder_replaces_only_what_it_writes(tmp_path: Path) -> None:
    from geosigns.atomic import atomic_folder

    out = tmp_path / "tour"
    (out / "images").mkdir(parents=True)
    (out / "images" / "old.jpg").write_text("old")
    (out / "mine.txt").write_text("keep")
    with pytest.raises(RuntimeError), atomic_folder(out) as stage:
        (stage / "gps.csv").write_text("half")
        raise RuntimeError("boom")
    assert sorted(p.name for p in out.iterdir()) == ["images", "mine.txt"]
    with atomic_folder(out) as stage:
        (stage / "images").mkdir()
        (stage / "images" / "new.jpg").write_text("new")
        (stage / "gps.csv").write_text("gps")
    assert sorted(p.name for p in out.iterdir()) == ["gps.csv", "images", "mine.txt"]
    assert [p.name for p in (out / "images").iterdir()] == ["new.jpg"]
    assert [p.name for p in tmp_path.iterdir()] == ["tour"]  # no scratch folder left behind


def test_catalogue_simulator_fields_are_checked() -> None:
    rows = [
        {"code": "X:1", "width_mm": 600, "colour": "blue", "border": "#FFFFFF"},
        {"code": "X:2", "width_mm": 600, "kind": "plate", "under": ["X:1"]},
    ]
    cat = Catalogue.from_records(rows)
    assert cat["X:2"].under == ("X:1",) and cat["X:1"].colour == "blue"
    assert Catalogue.from_records(cat.to_records()) == cat
    assert "under" not in cat.to_records()[0]  # unset simulator fields stay out of model files
    with pytest.raises(GeosignsError, match="X:1: colour 'teal'"):
        Catalogue.from_records([{**rows[0], "colour": "teal"}])
    with pytest.raises(GeosignsError, match="not a main sign"):
        Catalogue.from_records([rows[0], {**rows[1], "under": ["X:9"]}])
    with pytest.raises(GeosignsError, match="only plates"):
        Catalogue.from_records([{**rows[0], "under": ["X:1"]}])


def test_builtin_plates_say_where_they_hang() -> None:
    cat = load_catalogue()
    assert cat["DE:1022-10"].under == ("DE:239", "DE:242.1", "DE:267")
    assert "DE:240" in cat["DE:1000-32"].under


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ({"code": "XX:1", "width_mm": math.nan}, "of a real sign, 50 to 5000 mm"),
        ({"code": "XX:1", "width_mm": math.inf}, "of a real sign"),
        ({"code": "XX:1", "width_mm": 0.3}, "of a real sign"),
        ({"code": "XX:1", "width_mm": 1e7}, "of a real sign"),
        ({"code": " ", "width_mm": 600}, "has an empty code"),
        ({"code": "XX:1", "width_mm": 600, "template": 5}, "has template 5"),
    ],
)
def test_catalogue_sizes_codes_and_templates_a_sign_can_have(row: dict[str, object], message: str) -> None:
    """Accepted before, these crashed the simulator's drawing (NaN, a 0.3 mm sign, an empty code's text
    width) or ran it out of memory (a 10 km sign)."""
    with pytest.raises(GeosignsError, match=message):
        Catalogue.from_records([row])


@pytest.mark.parametrize(
    "args",
    [
        ["simulate", "-o", "{tmp}/s", "--seed", str(2**32)],  # beyond numpy's seeds: an internal error
        ["simulate", "-o", "{tmp}/s", "--frames", "1000000000000"],  # 72.8 TiB
        ["simulate", "-o", "{tmp}/s", "--image-size", "²²x²²"],  # digits int() does not read: a traceback
        ["simulate", "-o", "{tmp}/s", "--sign-sizes", "nan"],  # a tour of NaN boxes, exit 0
        ["simulate", "-o", "{tmp}/s", "--gps-sigma-m", "1e200"],  # an RMS of inf, "every fix an outlier"
        ["train", "features", "--gtsrb", "{tmp}", "--exclude-classes", "99", "-o", "{tmp}/f.safetensors"],
        ["train", "features", "--gtsrb", "{tmp}", "--threads", str(2**63), "-o", "{tmp}/f.safetensors"],
    ],
)
def test_arguments_no_run_can_use_are_usage_errors(tmp_path: Path, args: list[str]) -> None:
    result = CliRunner().invoke(cli, [a.replace("{tmp}", str(tmp_path)) for a in args])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert not (tmp_path / "s").exists() and not (tmp_path / "f.safetensors").exists()


def test_validation_frames_are_not_the_training_frames(tmp_path: Path) -> None:
    """One CSV for --boxes and --validation had tuned t_c on the frames trained on, without a word."""
    (tmp_path / "boxes.csv").write_text("image,x1,y1,x2,y2,class\n")
    same = ["--boxes", str(tmp_path / "boxes.csv"), "--validation", str(tmp_path / "boxes.csv")]
    for command in (["train", "forest"], ["train", "finetune"], ["train", "box-regression"]):
        result = CliRunner().invoke(cli, [*command, *same, "-o", str(tmp_path / "m")])
        assert result.exit_code == 2 and "--validation is the --boxes file" in result.output, command
    assert not (tmp_path / "m").exists()


def test_a_model_that_cannot_be_written_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A full disk: safetensors' own error had been an internal error and left an empty folder (or the
    tensors without their README)."""
    from safetensors import SafetensorError

    import geosigns.detect.features as features
    from geosigns.detect.model import load_model, save_model

    def full(*args: object, **kwargs: object) -> None:
        raise SafetensorError("Error while serializing: I/O error: No space left on device (os error 28)")

    model = load_model()
    monkeypatch.setattr(features, "save_file", full)
    with pytest.raises(OSError, match="No space left on device") as caught:
        save_model(model, tmp_path / "m")
    assert caught.value.filename == str(tmp_path / "m" / "detector.safetensors")
    assert not (tmp_path / "m").exists() and list(tmp_path.iterdir()) == []
