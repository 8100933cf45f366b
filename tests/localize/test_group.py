"""Grouping rules of one tour's sightings: strays and passes."""

import numpy as np

from geosigns.config import LocalizeConfig
from geosigns.localize.fit import SignFit
from geosigns.localize.group import absorb_strays, merge_passes
from geosigns.localize.sightings import Sightings

CFG = LocalizeConfig()


def _sightings(camera_xy: list[list[float]], point_xy: list[list[float]], time_s: list[float]) -> Sightings:
    """Sightings of one class on one tour, each in its own frame."""
    cam, pts = np.asarray(camera_xy, float), np.asarray(point_xy, float)
    n = len(cam)
    delta = pts - cam
    distance = np.hypot(delta[:, 0], delta[:, 1])
    ray = np.degrees(np.arctan2(delta[:, 0], delta[:, 1])) % 360.0
    return Sightings(
        camera_xy=cam,
        point_xy=pts,
        distance_m=distance,
        heading_deg=ray,
        ray_deg=ray,
        gps_sigma_m=np.full(n, 2.0),
        time_s=np.asarray(time_s, float),
        tour=np.zeros(n, int),
        file=np.arange(n),
        box_xyxy=np.tile([0.0, 0.0, 10.0, 10.0], (n, 1)),
        class_code=np.zeros(n, int),
        classes=("DE:240",),
        tour_names=("",),
        depth_m=distance,
        above_camera_m=np.full(n, np.nan),
    )


APPROACH = [[0.0, -30.0], [0.0, -20.0], [0.0, -10.0]]


def test_a_stray_joins_a_group_only_inside_one_of_its_passes() -> None:
    """A group of two passes of one tour, 1400 s apart: a stray seen between them (700 s, 300 m east) had
    been absorbed by the "inside its track in time" rule, whatever its position."""
    target_times = [0.0, 2.0, 4.0, 1400.0, 1402.0, 1404.0]
    for stray_time_s, absorbed in ((700.0, False), (3.0, True)):  # 3 s: a GPS jump mid-pass
        s = _sightings(
            [*APPROACH, *APPROACH, [300.0, -10.0]],
            [[3.0, 0.0]] * 6 + [[303.0, 0.0]],
            [*target_times, stray_time_s],
        )
        labels = np.array([0] * 6 + [1])
        out = absorb_strays(s, labels, {0: np.array([3.0, 0.0])}, np.ones((1, 1), bool), CFG)
        assert bool(out[6] == 0) is absorbed, stray_time_s


def test_groups_whose_times_interleave_are_different_passes_and_may_merge() -> None:
    """Group A seen at 0-4 s and 1400-1404 s, group B at 700-704 s: their spans overlap, but no sighting
    of one is within the correlation time of the other's, so they are separate passes (they had been
    forbidden to merge, as one pass)."""
    fits = {0: SignFit(np.array([3.0, 0.0]), np.eye(2), 2), 1: SignFit(np.array([3.5, 0.0]), np.eye(2), 1)}
    compatible = np.ones((1, 1), bool)
    labels = np.array([0, 0, 0, 1, 1, 1, 0, 0, 0])
    for times, merged in (
        ([0, 2, 4, 700, 702, 704, 1400, 1402, 1404], True),
        ([0, 2, 4, 10, 12, 14, 1400, 1402, 1404], False),  # B within one of A's passes: two signs
    ):
        s = _sightings(APPROACH * 3, [[3.0, 0.0]] * 9, [float(t) for t in times])
        out = merge_passes(s, labels, fits, compatible, CFG)
        assert bool(len(np.unique(out)) == 1) is merged, times
