from pathlib import Path

import numpy as np
import pytest
from jpegs import plain_jpeg, write

from geosigns.errors import TourFormatError
from geosigns.ingest import load_tour

T0_MS = 1_612_636_748_000


def simra_text(n_s: int = 30, gyro: bool = True) -> str:
    """A ride in the SimRa 72#1 layout: GPS every 3 s (moving north), sensor rows every 200 ms."""
    lines = [
        "72#1",
        "key,lat,lon,ts,bike,childCheckBox,trailerCheckBox,pLoc,incident,i1,i2,i3,i4,i5,i6,i7,i8,i9,scary,desc,i10",
        "1,52.5,13.4,1612637232418,0,0,0,0,1,0,0,0,0,0,0,0,0,0,0,,0",
        "",
        "=========================",
        "72#1",
        "lat,lon,X,Y,Z,timeStamp,acc,a,b,c,obsDistanceLeft1,obsDistanceLeft2,obsDistanceRight1,obsDistanceRight2,"
        "obsClosePassEvent",
    ]
    for i in range(n_s * 5):
        t_ms = T0_MS + 200 * i
        g = "0.1,0.2,0.3" if gyro else "0.0,0.0,0.0"
        if i % 15 == 0:
            lat = 52.5 + (i / 5) * 4.0 / 111_195
            lines.append(f"{lat:.8f},13.4,0.5,0.2,9.7,{t_ms},6.5,{g},,,,,")
        else:
            lines.append(f",,0.5,0.2,9.7,{t_ms},,{g},,,,,")
    return "\n".join(lines) + "\n"


def simra_tour(root: Path, text: str, n_frames: int = 20) -> Path:
    (root / "VM2_12345").write_text(text)
    image = plain_jpeg()
    rows = ["file,time"]
    for i in range(n_frames):
        write(root / "images" / f"f{i:02d}.jpg", image)
        rows.append(f"f{i:02d}.jpg,{T0_MS + 1000 * (i + 1)}")  # epoch milliseconds
    (root / "frames.csv").write_text("\n".join(rows) + "\n")
    return root


def test_simra_ride_is_the_gps_and_sensor_source(tmp_path: Path) -> None:
    tour = load_tour(simra_tour(tmp_path, simra_text()))
    assert tour.source == "simra" and tour.problems == ()
    assert len(tour.gps) == 10 and len(tour.accelerometer) == 150 and len(tour.gyroscope) == 150
    np.testing.assert_allclose(tour.gps["accuracy_m"], 6.5)
    np.testing.assert_allclose(tour.frames["speed_mps"], 4.0, atol=0.05)  # derived from positions
    heading = tour.frames["heading_deg"].to_numpy()
    assert np.all(np.minimum(heading, 360 - heading) < 1.0)
    assert tour.frames["time_s"].iat[0] == pytest.approx(T0_MS / 1000 + 1)


def test_all_zero_gyroscope_is_dropped_and_reported(tmp_path: Path) -> None:
    tour = load_tour(simra_tour(tmp_path, simra_text(gyro=False)))
    assert tour.gyroscope is None
    assert any("gyroscope columns a,b,c are all zero" in p for p in tour.problems)


def test_ride_cut_off_mid_line_loses_only_the_partial_row(tmp_path: Path) -> None:
    text = simra_text()
    tour = load_tour(simra_tour(tmp_path, text[: len(text) - 25]))
    assert len(tour.accelerometer) == 149
    assert any("ends mid-line" in p for p in tour.problems)


def test_simra_file_without_ride_section_is_fatal(tmp_path: Path) -> None:
    text = simra_text()
    simra_tour(tmp_path, text[: text.index("=====")])
    with pytest.raises(TourFormatError, match="not a complete SimRa ride file"):
        load_tour(tmp_path)


def test_two_simra_files_are_ambiguous(tmp_path: Path) -> None:
    simra_tour(tmp_path, simra_text())
    (tmp_path / "VM2_other").write_text(simra_text())
    with pytest.raises(TourFormatError, match="holds 2 SimRa ride files"):
        load_tour(tmp_path)
