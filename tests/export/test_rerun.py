import re
from pathlib import Path

import pandas as pd
import pytest
from export_tables import Tables

from geosigns.errors import GeosignsError
from geosigns.export.rerun import box_fates, class_ids, write_recording


def _entities(path: Path) -> dict[str, tuple[int, bool, str]]:
    """Entity path → (rows on the timeline, has static data, all columns) from the recording's summary."""
    from rerun.chunk import RrdReader

    found: dict[str, tuple[int, bool, str]] = {}
    for line in RrdReader(path).store().summary().splitlines():
        m = re.match(r"(\S+) rows=(\d+) static=(True|False) timelines=\[.*?\] cols=\[(.*)\]", line)
        if m:
            rows, static, cols = found.get(m.group(1), (0, False, ""))
            is_static = m.group(3) == "True"
            found[m.group(1)] = (
                rows + (0 if is_static else int(m.group(2))),
                static or is_static,
                cols + m.group(4),
            )
    return found


@pytest.fixture
def recording(tables: Tables, tmp_path: Path) -> Path:
    return write_recording(
        tmp_path / "out" / "tour.rrd",
        tour=tables.tour,
        decisions=tables.decisions,
        detections=tables.detections,
        observations=tables.observations,
        signs=tables.signs,
        name="ride",
    )


def test_recording_is_a_complete_rrd_file_and_nothing_else(recording: Path) -> None:
    data = recording.read_bytes()
    assert data[:3] == b"RRF" and len(data) > 1000
    assert [p.name for p in recording.parent.iterdir()] == ["tour.rrd"]  # no temp file left


def test_a_disk_too_full_for_the_recording_is_a_clear_error_before_writing(
    tables: Tables, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # rerun's file sink, out of space, waits forever for its writer: checked before it starts
    import shutil

    import geosigns.export.rerun as export_rerun

    out = tmp_path / "full"
    out.mkdir()
    monkeypatch.setattr(export_rerun.shutil, "disk_usage", lambda _: shutil._ntuple_diskusage(1, 1, 2**20))
    with pytest.raises(GeosignsError, match=r"not enough free space for tour.rrd .*1 MiB free"):
        write_recording(
            out / "tour.rrd",
            tour=tables.tour,
            decisions=tables.decisions,
            detections=tables.detections,
            observations=tables.observations,
            signs=tables.signs,
        )
    assert list(out.iterdir()) == []


def test_every_kind_of_data_lands_on_its_entity(recording: Path, tables: Tables) -> None:
    entities = _entities(recording)
    n_frames = len(tables.tour.frames)
    assert entities["/camera/image"][0] == n_frames  # one JPEG per frame, and the static pinhole
    assert "EncodedImage:blob" in entities["/camera/image"][2]
    assert "Pinhole:image_from_camera" in entities["/camera/image"][2]
    assert entities["/camera/image/detections"][0] == n_frames  # boxes, or a clearing empty batch
    assert "Boxes2D:labels" in entities["/camera/image/detections"][2]
    assert entities["/world/track"][1] and "GeoLineStrings" in entities["/world/track"][2]
    assert entities["/world/position"][0] == n_frames
    assert entities["/world/signs"][1] and "GeoPoints:radii" in entities["/world/signs"][2]
    # the 2 frames with observations, each followed by a frame that clears them from the map
    assert entities["/world/observations"][0] == 4 and entities["/world/observations/rays"][0] == 4
    assert entities["/sensors/accel/norm"][0] == len(tables.tour.accelerometer)
    assert entities["/sensors/speed_mps"][0] == n_frames
    assert entities["/filter/keep"][0] == n_frames
    assert entities["/filter/log"][0] == int(tables.decisions["keep"].sum())


def test_class_ids_are_stable_and_start_at_one() -> None:
    assert class_ids(["DE:240", "DE:237", "DE:240"]) == {"DE:237": 1, "DE:240": 2}


def test_each_box_says_what_became_of_it() -> None:
    corners = {
        "x1": [10.0, 50.0, 90.0],
        "y1": [5.0, 5.0, 5.0],
        "x2": [20.0, 60.0, 99.0],
        "y2": [15.0, 15.0, 14.0],
    }
    boxes = pd.DataFrame({"class": ["DE:240", "DE:240", "DE:267"], "score": [0.9, 0.8, 0.7], **corners})
    # the first two became observations (their corners as a CSV round trip leaves them); the third is too far
    observations = pd.DataFrame(
        {
            "x1": [10.000000001, 50.0],
            "y1": [5.0, 5.0],
            "x2": [20.0, 60.0],
            "y2": [15.0, 15.0],
            "sign_id": [2, -1],
            "not_mapped": [None, "implausible_height"],
        }
    )
    assert box_fates(boxes, observations) == ["sign 2", "not mapped: implausible_height", "not localized"]
    assert box_fates(boxes, None) == ["not localized"] * 3
