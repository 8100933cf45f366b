import dataclasses

import geopandas as gpd
import numpy as np
import pandas as pd
import pytest
from localize_ride import CAMERA, START_LAT, START_LON, TrueSign, ride

from geosigns.catalogue import load_catalogue
from geosigns.config import LocalizeConfig
from geosigns.geometry import RADIUS_68_PER_SIGMA
from geosigns.localize.fuse import fuse, fusion_counts
from geosigns.localize.project import GEOD, geodesic_distance_m, project_detections
from geosigns.records import DETECTION_COLUMNS

CAT = load_catalogue()
CFG = LocalizeConfig()


def _observe(signs: list[TrueSign], **kwargs: object) -> tuple[gpd.GeoDataFrame, pd.DataFrame]:
    frames, detections, truth = ride(signs, **kwargs)  # type: ignore[arg-type]
    return project_detections(frames, detections, CAT, CAMERA), truth


def _errors(signs: gpd.GeoDataFrame, truth: pd.DataFrame) -> np.ndarray:
    return np.array(
        [
            geodesic_distance_m(t.lat, t.lon, signs.geometry.y, signs.geometry.x).min()
            for t in truth.itertuples()
        ]
    )


def test_one_ride_gives_one_sign_per_post_with_plates_merged() -> None:
    signs_true = [
        TrueSign("DE:240", 60.0, 4.0),
        TrueSign("DE:237", 120.0, 3.0),
        TrueSign("DE:239", 170.0, 4.0),
        TrueSign("DE:1022-10", 170.0, 4.0, height_m=0.45, top_m=0.65),
    ]
    obs, truth = _observe(signs_true, gps_offset_m=(1.0, -2.0))
    obs_out, signs = fuse(obs, CAT, CFG)
    assert sorted(signs["traffic_sign"]) == ["DE:237", "DE:239,1022-10", "DE:240"]
    # true boxes: the only error left is the GPS offset shared by all frames (the floor)
    np.testing.assert_allclose(_errors(signs, truth), np.hypot(1.0, -2.0), atol=0.05)
    np.testing.assert_allclose(signs["direction"], 270.0, atol=0.1)  # eastbound rider, sign faces west
    # one pass: the radius is the GPS floor (68 % radius = the reported accuracy), not shrunk by n; the
    # sign's unknown size widens it a little
    _, catalogue_sized = fuse(obs, CAT, dataclasses.replace(CFG, other_size_share=0.0))
    assert catalogue_sized["accuracy_m"].between(2.9, 3.5).all()
    assert (signs["accuracy_m"] / CFG.accuracy_scale).between(catalogue_sized["accuracy_m"], 4.0).all()
    assert (signs["n_passes"] == 1).all()
    post = signs.loc[signs["traffic_sign"] == "DE:239,1022-10"].iloc[0]
    assert (
        post["n_observations"]
        == obs.loc[obs["traffic_sign"].isin(["DE:239", "DE:1022-10"]), "file"].nunique()
    )
    assert set(obs_out["sign_id"]) == set(signs["sign_id"])


@pytest.mark.parametrize(("width_m", "miss_m"), [(0.42, 5.0), (0.75, 0.5)])
def test_a_sign_of_another_size_class_is_placed_by_its_bearings(width_m: float, miss_m: float) -> None:
    """A size-class-1 (420 mm) or -3 (750 mm) sign read as the catalogue's 600 mm: every box distance
    43 % too long or 20 % too short."""
    sign = TrueSign("DE:240", 100.0, 4.0, width_m=width_m, height_m=width_m)
    obs, truth = _observe([sign], gps_offset_m=(1.0, -2.0))
    floor_m = np.hypot(1.0, -2.0)
    fixed_obs, fixed = fuse(obs, CAT, dataclasses.replace(CFG, other_size_share=0.0))
    obs_out, signs = fuse(obs, CAT, CFG)
    assert _errors(fixed, truth)[0] > floor_m + miss_m  # the size taken as known: off along the rays
    assert _errors(signs, truth)[0] < floor_m + 0.1
    assert _errors(signs, truth)[0] < signs["accuracy_m"].iat[0]  # the fitted class's radius holds it
    assert fusion_counts(obs_out, signs)["signs_of_another_size_class"] == 1
    assert fusion_counts(fixed_obs, fixed)["signs_of_another_size_class"] == 0


def test_nearby_signs_of_one_class_stay_apart() -> None:
    obs, truth = _observe([TrueSign("DE:240", 60.0, 4.0), TrueSign("DE:240", 75.0, 4.0)])
    _, signs = fuse(obs, CAT, CFG)
    assert len(signs) == 2
    assert _errors(signs, truth).max() < 0.1


def test_signs_facing_opposite_ways_on_one_post_are_two_signs() -> None:
    east, truth = _observe([TrueSign("DE:240", 100.0, 4.0)])
    # a westbound ride from 200 m east passes the same post, its own sign on the rider's left
    lon, lat, _ = GEOD.fwd(START_LON, START_LAT, 90.0, 200.0)
    west, west_truth = _observe(
        [TrueSign("DE:240", 100.0, -4.0)], heading_deg=270.0, prefix="w", start=(lat, lon)
    )
    assert geodesic_distance_m(truth.lat[0], truth.lon[0], west_truth.lat[0], west_truth.lon[0])[()] < 0.01
    _, signs = fuse(pd.concat([east, west], ignore_index=True), CAT, CFG)
    assert sorted(signs["direction"].round()) == [90.0, 270.0]


def test_a_rider_turning_at_a_sign_keeps_it_one_sign() -> None:
    # the camera swings 70° while the sign stays where its rays point (it slides to the image's edge):
    # the headings differ by more than max_facing_diff_deg, the rays to the sign do not
    obs, truth = _observe([TrueSign("DE:240", 60.0, 4.0)])
    late = obs["time_s"] >= obs["time_s"].median()
    obs.loc[late, "camera_heading_deg"] = (obs.loc[late, "camera_heading_deg"] - 70.0) % 360.0
    _, signs = fuse(obs, CAT, CFG)
    assert len(signs) == 1 and _errors(signs, truth).max() < 0.1


def test_part_detections_join_the_sign_that_contains_them() -> None:
    obs, _ = _observe([TrueSign("DE:240", 80.0, 4.0)])
    obs.loc[obs.index[::2], "traffic_sign"] = "DE:237"  # the detector sees only the bicycle at times
    _, signs = fuse(obs, CAT, CFG)
    assert signs["traffic_sign"].tolist() == ["DE:240"]


def test_a_wild_sighting_barely_moves_the_sign() -> None:
    obs, truth = _observe([TrueSign("DE:240", 80.0, 4.0)])
    clean = _errors(fuse(obs, CAT, CFG)[1], truth)[0]
    i = obs.index[len(obs) // 2]
    row = obs.loc[i]
    lon, lat, _ = GEOD.fwd(row.camera_lon, row.camera_lat, row.bearing_deg, 1.5 * row.distance_m)
    obs.loc[i, "distance_m"] = 1.5 * row.distance_m  # a box far too small
    obs.loc[i, "geometry"] = gpd.points_from_xy([lon], [lat])[0]
    _, signs = fuse(obs, CAT, CFG)
    assert len(signs) == 1
    assert _errors(signs, truth)[0] < clean + 0.3  # the wild point is ~10 m off


def test_passes_of_several_tours_fuse_and_shrink_the_error_and_radius() -> None:
    offsets = [(3.0, 1.0), (-2.0, 2.0), (-1.0, -3.0), (1.0, -1.0)]
    parts = []
    for k, off in enumerate(offsets):
        obs, truth = _observe([TrueSign("DE:240", 80.0, 4.0)], gps_offset_m=off, prefix=f"t{k}-")
        parts.append(obs.assign(tour=f"tour{k}"))
    cfg = dataclasses.replace(CFG, shared_error_m=0.0)  # what the passes measure: it shrinks as 1/√N
    one = fuse(parts[0], CAT, cfg)[1]
    _, fused = fuse(pd.concat(parts, ignore_index=True), CAT, cfg)
    assert len(fused) == 1 and fused["n_passes"].iloc[0] == 4
    mean_offset = np.mean(offsets, axis=0)
    assert _errors(fused, truth)[0] == pytest.approx(np.hypot(*mean_offset), abs=0.1)
    assert fused["accuracy_m"].iloc[0] == pytest.approx(one["accuracy_m"].iloc[0] / 2.0, rel=0.1)
    assert fused["n_observations"].iloc[0] == sum(len(p) for p in parts)


def test_the_error_every_pass_shares_stays_in_the_radius_of_many_passes() -> None:
    parts = []
    for k in range(16):
        obs, _ = _observe([TrueSign("DE:240", 80.0, 4.0)], gps_offset_m=(0.0, 0.0), prefix=f"t{k}-")
        parts.append(obs.assign(tour=f"tour{k}"))
    obs = pd.concat(parts, ignore_index=True)
    one_class = dataclasses.replace(CFG, other_size_share=0.0)
    without = fuse(obs, CAT, dataclasses.replace(one_class, shared_error_m=0.0))[1]
    shared = fuse(obs, CAT, dataclasses.replace(one_class, shared_error_m=1.0))[1]
    assert len(without) == len(shared) == 1 and shared["n_passes"].iloc[0] == 16
    assert shared.geometry.iloc[0].equals(without.geometry.iloc[0])  # a radius, not a position
    # 16 passes shrink the rest to a quarter; the shared metre stays, in quadrature

    def per_axis(signs: gpd.GeoDataFrame) -> float:
        return float(signs["accuracy_m"].iloc[0]) / (CFG.accuracy_scale * RADIUS_68_PER_SIGMA)

    assert per_axis(without) < 0.6
    assert per_axis(shared) ** 2 == pytest.approx(per_axis(without) ** 2 + 1.0, abs=0.02)
    mixed = fuse(obs, CAT, dataclasses.replace(CFG, shared_error_m=1.0))[1]  # size classes: the mixture's σ
    assert mixed["accuracy_m"].iloc[0] > CFG.accuracy_scale * RADIUS_68_PER_SIGMA * 1.0


def test_no_observations_give_no_signs() -> None:
    obs, _ = _observe([])
    obs_out, signs = fuse(obs, CAT, CFG)
    assert len(signs) == 0 and "traffic_sign" in signs.columns and signs.crs == "EPSG:4326"
    assert "sign_id" in obs_out.columns


def test_a_gps_jump_inside_a_track_does_not_make_a_second_sign() -> None:
    frames, detections, truth = ride([TrueSign("DE:240", 80.0, 4.0)])
    seen = sorted(set(detections["file"]))
    jumped = frames["file"].isin(seen[2:4])  # two frames in the middle of the sightings
    frames.loc[jumped, "lat"] += 12.0 / 111_000.0  # 12 m north, the accuracy says nothing
    obs = project_detections(frames, detections, CAT, CAMERA)
    _, signs = fuse(obs, CAT, CFG)
    assert len(signs) == 1
    # the jumped sightings also fit a larger sign a little better: the size doubt may move the sign,
    # and its radius says so
    assert _errors(signs, truth)[0] < signs["accuracy_m"].iat[0]
    _, sized = fuse(obs, CAT, dataclasses.replace(CFG, other_size_share=0.0))
    assert _errors(sized, truth)[0] < 1.0  # the robust fit leaves the jumped sightings out


def test_the_same_sign_from_two_tours_stays_one_sign_but_neighbours_do_not_merge() -> None:
    signs_true = [TrueSign("DE:240", 60.0, 4.0), TrueSign("DE:240", 90.0, 4.0)]
    a, truth = _observe(signs_true, gps_offset_m=(2.0, 1.5), prefix="a")
    b, _ = _observe(signs_true, gps_offset_m=(-1.5, -2.0), prefix="b")
    obs = pd.concat([a.assign(tour="a"), b.assign(tour="b")], ignore_index=True)
    _, signs = fuse(obs, CAT, CFG)
    assert len(signs) == 2 and (signs["n_passes"] == 2).all()
    assert _errors(signs, truth).max() < 0.6  # the two passes' GPS errors nearly cancel


def test_a_season_of_rides_keeps_each_sign_one_sign() -> None:
    # 24 rides of one route, honest GPS: 276 pairs of rides per sign, of which a few lie beyond the gate
    # by chance; the mean pair decides (complete linkage split some of these signs)
    obs = _phone(1.0, n_tours=24, n_signs=8, seed=3)
    observations, signs = fuse(obs, CAT, CFG)
    assert len(signs) == 8 and (signs["n_passes"] == 24).all()
    assert fusion_counts(observations, signs)["signs_of_several_passes"] == 8


def _second_approach(
    truth: pd.DataFrame, heading_deg: float, along_m: float, right_m: float
) -> tuple[float, float]:
    """The start (lat, lon) of a straight ride on ``heading_deg`` that passes the sign of ``truth`` at
    ``along_m`` ahead and ``right_m`` to the right."""
    lon, lat, _ = GEOD.fwd(truth.lon[0], truth.lat[0], heading_deg - 90.0, right_m)
    lon, lat, _ = GEOD.fwd(lon, lat, heading_deg + 180.0, along_m)
    return float(lat), float(lon)


def test_one_tour_passing_a_sign_again_from_another_street_joins_its_passes() -> None:
    # eastbound, then minutes later from the north-west: the rays of the two passes differ by 26-74°, so
    # the grouping splits them; the passes' signs face alike on average (50°) and join, as two tours' would
    first, truth = _observe([TrueSign("DE:240", 60.0, 4.0)])
    second, _ = _observe(
        [TrueSign("DE:240", 60.0, 4.0)],
        heading_deg=140.0,
        start=_second_approach(truth, 140.0, 60.0, 4.0),
        prefix="b",
        start_time_s=float(first["time_s"].max()) + 700.0,
    )
    obs = gpd.GeoDataFrame(pd.concat([first, second], ignore_index=True), crs=first.crs)
    _, signs = fuse(obs, CAT, CFG)
    assert len(signs) == 1 and signs["n_passes"].item() == 2 and _errors(signs, truth).max() < 0.5


def test_neighbours_seen_on_every_ride_of_a_season_stay_apart() -> None:
    # two signs of one class 8 m apart: within the gate of each other across rides, but every ride saw
    # both, and two signs of one ride never share a cluster
    rng = np.random.default_rng(5)
    parts = []
    for k in range(12):
        offset = rng.normal(0.0, 2.0, 2)
        obs, truth = _observe(
            [TrueSign("DE:240", 60.0, 4.0), TrueSign("DE:240", 68.0, 4.0)],
            gps_offset_m=(float(offset[0]), float(offset[1])),
            prefix=f"r{k}-",
            start_time_s=1.7e9 + 3600.0 * k,
        )
        parts.append(obs.assign(tour=f"ride{k}"))
    _, signs = fuse(gpd.GeoDataFrame(pd.concat(parts, ignore_index=True), crs=parts[0].crs), CAT, CFG)
    assert len(signs) == 2 and (signs["n_passes"] == 12).all()
    assert _errors(signs, truth).max() < 1.5


def test_signs_say_when_they_were_seen_and_in_which_frames() -> None:
    obs, _ = _observe([TrueSign("DE:240", 60.0, 4.0)])
    _, signs = fuse(obs, CAT, CFG)
    sign = signs.iloc[0]
    seen = obs.sort_values("time_s")
    assert sign["frames"] == list(dict.fromkeys(seen["file"]))
    assert len(sign["frames"]) == sign["n_observations"]
    first = pd.Timestamp(sign["first_seen"])
    assert first.tzinfo is not None and sign["first_seen"].endswith("Z")
    assert first.timestamp() == pytest.approx(seen["time_s"].iloc[0], abs=1e-3)
    assert pd.Timestamp(sign["last_seen"]).timestamp() == pytest.approx(seen["time_s"].iloc[-1], abs=1e-3)
    # fused across tours, a frame is named with its tour
    both = pd.concat([obs.assign(tour="a"), obs.assign(tour="b")], ignore_index=True)
    _, fused = fuse(gpd.GeoDataFrame(both, crs=obs.crs), CAT, CFG)
    assert len(fused) == 1 and fused["n_passes"].iat[0] == 2
    named = fused["frames"].iat[0]
    assert sorted(named) == sorted(f"{tour}/{f}" for tour in ("a", "b") for f in sign["frames"])
    assert [f.split("/", 1)[1] for f in named] == [f for f in sign["frames"] for _ in "ab"]  # in time order
    # a fusion of tours of which only one saw signs names its frames alike
    _, alone = fuse(gpd.GeoDataFrame(obs.assign(tour="a"), crs=obs.crs), CAT, CFG, tours_named=True)
    assert alone["frames"].iat[0] == [f"a/{f}" for f in sign["frames"]]


def test_one_sign_named_by_two_classes_becomes_one_sign_of_the_stronger_class() -> None:
    frames, detections, _ = ride([TrueSign("DE:240", 80.0, 4.0), TrueSign("DE:237", 160.0, 4.0)])
    flip = detections.index[(detections["class"] == "DE:240")][::3]  # every third box says 241-30
    detections.loc[flip, "class"] = "DE:241-30"
    detections.loc[flip, "score"] = 0.6
    obs = project_detections(frames, detections, CAT, CAMERA)
    _, signs = fuse(obs, CAT, CFG)
    assert sorted(signs["traffic_sign"]) == ["DE:237", "DE:240"]
    assert signs.loc[signs["traffic_sign"] == "DE:240", "n_observations"].item() == len(
        detections.loc[detections["class"].isin(["DE:240", "DE:241-30"]), "file"].unique()
    )
    _, apart = fuse(obs, CAT, LocalizeConfig(same_post_radius_m=0.0))
    assert sorted(apart["traffic_sign"]) == ["DE:237", "DE:240", "DE:241-30"]


def test_two_classes_seen_together_on_one_post_stay_two_signs() -> None:
    obs, _ = _observe([TrueSign("DE:240", 80.0, 4.0), TrueSign("DE:244.1", 80.0, 4.0, top_m=-0.7)])
    _, signs = fuse(obs, CAT, CFG)
    assert sorted(signs["traffic_sign"]) == ["DE:240", "DE:244.1"]


def test_a_weak_sign_seen_in_one_frame_only_is_not_mapped() -> None:
    frames, detections, _ = ride([TrueSign("DE:240", 80.0, 4.0)])
    lone = detections.iloc[[0]].assign(file=frames["file"].iloc[-1], score=0.3)  # a false box at the end
    lone["class"] = "DE:267"
    obs = project_detections(frames, pd.concat([detections, lone], ignore_index=True), CAT, CAMERA)
    obs_out, every = fuse(obs, CAT, LocalizeConfig(min_single_view_score=0.0))
    assert sorted(every["traffic_sign"]) == ["DE:240", "DE:267"]  # 0: every sign is mapped
    obs_out, confirmed = fuse(obs, CAT, CFG)
    assert list(confirmed["traffic_sign"]) == ["DE:240"]
    assert (obs_out.loc[obs_out["traffic_sign"] == "DE:267", "sign_id"] == -1).all()
    assert obs_out.loc[obs_out["traffic_sign"] == "DE:267", "not_mapped"].item() == "seen_once_low_score"
    assert fusion_counts(obs_out, confirmed)["observations_not_mapped"] == 1
    assert set(obs_out["sign_id"]) == {-1, *confirmed["sign_id"]}


def test_a_plate_without_its_main_sign_is_not_mapped_unless_asked() -> None:
    obs, _ = _observe([TrueSign("DE:240", 60.0, 4.0), TrueSign("DE:1022-10", 140.0, 4.0, height_m=0.45)])
    obs_out, signs = fuse(obs, CAT, CFG)
    assert list(signs["traffic_sign"]) == ["DE:240"]
    assert (obs_out.loc[obs_out["traffic_sign"] == "DE:1022-10", "sign_id"] == -1).all()
    assert (obs_out.loc[obs_out["traffic_sign"] == "DE:1022-10", "not_mapped"] == "lone_plate").all()
    _, every = fuse(obs, CAT, LocalizeConfig(map_lone_plates=True))
    assert sorted(every["traffic_sign"]) == ["DE:1022-10", "DE:240"]


def test_a_composite_box_around_its_part_is_the_same_sign() -> None:
    # every other frame also has a DE:244.1 box around the DE:237 (the sign with a rim of background),
    # lifted by the parts bonus: its box is 1.5x larger, so its distance and single-view point differ,
    # but it is the same sign, and the frames that show the DE:237 alone name it
    frames, detections, _ = ride([TrueSign("DE:237", 80.0, 4.0)])
    around = detections.iloc[::2].copy().assign(score=1.05)
    cx, cy = (around["x1"] + around["x2"]) / 2, (around["y1"] + around["y2"]) / 2
    half = (around["x2"] - around["x1"]) * 0.75
    around = around.assign(**{"class": "DE:244.1", "x1": cx - half, "x2": cx + half})
    around = around.assign(y1=cy - half, y2=cy + half)
    obs = project_detections(frames, pd.concat([detections, around], ignore_index=True), CAT, CAMERA)
    obs_out, signs = fuse(obs, CAT, CFG)
    assert signs["traffic_sign"].tolist() == ["DE:237"]
    assert signs["n_observations"].item() == detections["file"].nunique()
    assert fusion_counts(obs_out, signs) == {
        "signs_seen_once": 0,
        "signs_merged_from_several_classes": 1,
        "signs_of_several_passes": 0,
        "observations_not_mapped": 0,
        "signs_of_another_size_class": 0,
        "signs_at_implausible_height": 0,
        "camera_pitch_deg": {"": None},  # one sign: too few to measure the pitch
        "repeat_pass_pairs": 0,
        "independent_pairs": 0.0,
        "accuracy_factor": 1.0,
        "bearing_noise_factor": 1.0,  # one sign: too few residuals to measure the noise
        "distance_noise_factor": 1.0,
        "size_class_shares": None,
        "size_class_mixture_shares": None,
    }
    # the same boxes beside each other (not nested) are two signs on one post
    beside = around.assign(x1=around["x1"] + 3 * half, x2=around["x2"] + 3 * half)
    obs = project_detections(frames, pd.concat([detections, beside], ignore_index=True), CAT, CAMERA)
    assert sorted(fuse(obs, CAT, CFG)[1]["traffic_sign"]) == ["DE:237", "DE:244.1"]


def test_a_stray_does_not_join_a_sign_behind_the_camera_on_the_line_of_its_ray() -> None:
    # a DE:241-30 on the left at 97 m, a DE:240 on the right at 118 m; in the last frame of the 240 its
    # pictogram is also found as a DE:237 (half the box, twice the distance): the ray of that stray, run
    # backwards, passes by the 241-30 just passed, at a plausible distance; it must not join it
    frames, detections, _ = ride([TrueSign("DE:241-30", 97.0, -4.0), TrueSign("DE:240", 118.0, 4.0)])
    last = detections.loc[detections["class"] == "DE:240", "file"].max()
    box = detections[(detections["file"] == last) & (detections["class"] == "DE:240")].iloc[[0]]
    cx, cy = (box["x1"] + box["x2"]) / 2, (box["y1"] + box["y2"]) / 2
    half = (box["x2"] - box["x1"]) * 0.25
    pictogram = box.assign(x1=cx - half, x2=cx + half, y1=cy - half, y2=cy + half, score=0.9)
    pictogram["class"] = "DE:237"
    obs = project_detections(frames, pd.concat([detections, pictogram], ignore_index=True), CAT, CAMERA)
    obs_out, signs = fuse(obs, CAT, CFG)
    assert sorted(signs["traffic_sign"]) == ["DE:240", "DE:241-30"]
    of_241 = obs_out.loc[obs_out["traffic_sign"] == "DE:241-30", "sign_id"].unique()
    assert obs_out.loc[obs_out["traffic_sign"] == "DE:237", "sign_id"].item() not in of_241


def _tours(errors_m: np.ndarray) -> gpd.GeoDataFrame:
    """Tours past the same signs, one every 150 m (30 s: the GPS correlation time); ``errors_m``
    (tours, signs, 2) is each tour's GPS error (east, north) while it passes each sign."""
    parts = []
    for k, tour_errors in enumerate(errors_m):
        for j, error in enumerate(tour_errors):
            frames, detections, _ = ride(
                [TrueSign("DE:240", 30.0, 4.0)],
                length_m=60.0,
                gps_offset_m=(float(error[0]), float(error[1])),
                prefix=f"t{k}-s{j}-",
                start=(START_LAT, START_LON + 0.0025 * j),  # ~170 m apart
            )
            frames["time_s"] += 30.0 * j
            parts.append(project_detections(frames, detections, CAT, CAMERA).assign(tour=f"tour{k}"))
    return gpd.GeoDataFrame(pd.concat(parts, ignore_index=True), crs=parts[0].crs)


def _phone(ratio: float, n_tours: int = 2, n_signs: int = 30, seed: int = 0) -> gpd.GeoDataFrame:
    """Tours whose GPS errors are ``ratio`` × what the reported 3 m (68 %) promise, independent per sign."""
    sigma_axis = ratio * 3.0 / 1.515
    return _tours(np.random.default_rng(seed).normal(0.0, sigma_axis, (n_tours, n_signs, 2)))


def test_repeat_passes_measure_a_phone_that_under_reports_its_accuracy() -> None:
    obs = _phone(1.6)
    _, raw = fuse(obs, CAT, LocalizeConfig(min_repeat_pairs=0))
    measured_obs, measured = fuse(obs, CAT, CFG)
    # the reported accuracy kept some passes of a sign apart; with the measured one they are one sign
    assert len(raw) > 30 and len(measured) == 30 and (measured["n_passes"] == 2).all()
    counts = fusion_counts(measured_obs, measured)
    assert counts["repeat_pass_pairs"] == 30 and counts["independent_pairs"] > 20
    assert 1.3 < counts["accuracy_factor"] < 2.0
    # the GPS part of the radius is scaled, the measurements' is not
    two_passes = raw.loc[raw["n_passes"] == 2, "accuracy_m"].median()
    assert 1.2 * two_passes < measured["accuracy_m"].median() < counts["accuracy_factor"] * two_passes
    assert fusion_counts(*fuse(obs, CAT, LocalizeConfig(min_repeat_pairs=0)))["accuracy_factor"] == 1.0


def test_repeat_passes_of_an_honest_phone_leave_the_radius_alone() -> None:
    counts = fusion_counts(*fuse(_phone(1.0), CAT, CFG))
    assert counts["independent_pairs"] > 20 and 0.8 < counts["accuracy_factor"] < 1.2


def test_repeat_passes_whose_errors_are_one_offset_count_once() -> None:
    # each tour one constant offset (a very long correlation time): 30 pairs, but one measurement
    errors = np.broadcast_to(np.array([[[3.0, 0.0]], [[-3.0, 0.0]]]), (2, 30, 2))
    counts = fusion_counts(*fuse(_tours(errors), CAT, CFG))
    assert counts["repeat_pass_pairs"] == 30 and counts["independent_pairs"] < 3
    assert counts["accuracy_factor"] == 1.0
    # one tour passing each sign once has no pair at all
    one = _phone(2.0, n_tours=1)
    assert fusion_counts(*fuse(one, CAT, CFG))["repeat_pass_pairs"] == 0


def test_passes_that_agree_better_than_reported_narrow_nothing(caplog: pytest.LogCaptureFixture) -> None:
    # they may share errors that their difference cannot show: the radius stays the reported one
    obs = _phone(0.05, n_tours=3)
    _, raw = fuse(obs, CAT, LocalizeConfig(min_repeat_pairs=0))
    with caplog.at_level("INFO", logger="geosigns.localize.fuse"):
        observations, signs = fuse(obs, CAT, CFG)
    counts = fusion_counts(observations, signs)
    assert counts["independent_pairs"] > 30 and counts["accuracy_factor"] == 1.0
    np.testing.assert_allclose(signs["accuracy_m"], raw["accuracy_m"])
    assert "beyond 0.33× the reported one" in caplog.text


def test_one_tour_passing_its_signs_again_later_measures_too() -> None:
    obs = _phone(1.0)
    second = obs["tour"] == "tour1"
    for gap_s, pairs in ((700.0, 30), (300.0, 0)):  # repeat_gap_s is 600 s: minutes apart share errors
        loop = obs.copy()
        loop.loc[second, "tour"] = "tour0"
        loop.loc[second, "time_s"] += gap_s
        assert fusion_counts(*fuse(loop, CAT, CFG))["repeat_pass_pairs"] == pairs


def _held(signs: gpd.GeoDataFrame, truth: pd.DataFrame) -> float:
    """The share of true signs inside the radius of their nearest fused sign."""
    inside = []
    for t in truth.itertuples():
        d = geodesic_distance_m(t.lat, t.lon, signs.geometry.y, signs.geometry.x)
        inside.append(d.min() <= signs["accuracy_m"].iloc[int(np.argmin(d))])
    return float(np.mean(inside))


def _noisy_ride(
    heading_sd_deg: float, size_sd: float, n_signs: int = 30, seed: int = 0, **sign_kwargs: float
) -> tuple[gpd.GeoDataFrame, pd.DataFrame]:
    """One ride past ``n_signs`` posts 60 m apart, each seen in ~7 frames; every frame's heading and every
    box's size off by the given noise (the configured noise is 3° and 10 %)."""
    rng = np.random.default_rng(seed)
    signs = [TrueSign("DE:240", 50.0 + 60.0 * k, 4.0, **sign_kwargs) for k in range(n_signs)]  # type: ignore[arg-type]
    frames, detections, truth = ride(signs, length_m=60.0 * n_signs + 50.0)
    frames["heading_deg"] += rng.normal(0.0, heading_sd_deg, len(frames))
    return project_detections(frames, _scaled_boxes(detections, size_sd, rng), CAT, CAMERA), truth


def _scaled_boxes(detections: pd.DataFrame, size_sd: float, rng: np.random.Generator) -> pd.DataFrame:
    """Every box scaled about its centre by exp(N(0, ``size_sd``)): a box size's error."""
    grow = np.exp(rng.normal(0.0, size_sd, len(detections)))
    cx, cy = (detections["x1"] + detections["x2"]) / 2, (detections["y1"] + detections["y2"]) / 2
    half_w, half_h = grow * (detections["x2"] - cx), grow * (detections["y2"] - cy)
    return detections.assign(x1=cx - half_w, x2=cx + half_w, y1=cy - half_h, y2=cy + half_h)


def test_the_sightings_misfit_measures_the_tours_ray_noise() -> None:
    obs, truth = _noisy_ride(heading_sd_deg=6.0, size_sd=0.2)
    obs_out, signs = fuse(obs, CAT, CFG)
    counts = fusion_counts(obs_out, signs)
    # twice the configured noise, measured lower: the configured σ also holds the GPS drift between
    # frames, which this ride lacks
    assert 1.2 < counts["bearing_noise_factor"] < 2.6 and 1.2 < counts["distance_noise_factor"] < 2.6
    _, configured = fuse(obs, CAT, dataclasses.replace(CFG, min_ray_residuals=0))
    # wider (1-14 % over seeds 0-3; the size pick under the measured noise narrows the classes' doubt)
    assert configured["accuracy_m"].median() * 1.03 < signs["accuracy_m"].median()
    assert _held(signs, truth) >= 0.68  # the noisy sightings' signs inside their widened radii


def test_quiet_sightings_narrow_the_radius_but_never_move_a_sign() -> None:
    obs, _ = _noisy_ride(heading_sd_deg=0.3, size_sd=0.01)
    obs_out, signs = fuse(obs, CAT, CFG)
    _, configured = fuse(obs, CAT, dataclasses.replace(CFG, min_ray_residuals=0))
    counts = fusion_counts(obs_out, signs)
    # far below the configured noise: narrowed by half at most (errors the sightings share stay unseen)
    assert counts["bearing_noise_factor"] == counts["distance_noise_factor"] == 0.5
    assert (signs["accuracy_m"] < configured["accuracy_m"]).all()
    np.testing.assert_allclose(signs.geometry.x, configured.geometry.x, atol=1e-9)  # weights as configured
    np.testing.assert_allclose(signs.geometry.y, configured.geometry.y, atol=1e-9)


def test_a_short_tour_keeps_the_configured_ray_noise() -> None:
    obs, _ = _noisy_ride(heading_sd_deg=6.0, size_sd=0.2, n_signs=3)
    counts = fusion_counts(*fuse(obs, CAT, CFG))
    assert counts["bearing_noise_factor"] == counts["distance_noise_factor"] == 1.0


def test_a_small_sign_seen_twice_takes_its_size_from_the_noise_the_tour_measured() -> None:
    """The filter leaves a sign two or three frames; under the configured 10 % box noise two sightings
    cannot tell a 420 mm sign from a 600 mm one 43 % farther, under the 5 % the tour measured they can
    (benchmarks/tours/size-classes: such signs were placed 5.8 m off with the configured noise's pick)."""
    rng = np.random.default_rng(0)
    small = np.arange(30) % 5 == 0
    posts = [
        TrueSign("DE:240", 50.0 + 60.0 * k, 4.0, 0.42 if s else 0.6, 0.42 if s else 0.6)
        for k, s in enumerate(small)
    ]
    frames, detections, truth = ride(posts, length_m=60.0 * 30 + 50.0)
    frames["heading_deg"] += rng.normal(0.0, 1.0, len(frames))
    kept = detections[detections["file"].isin(set(frames["file"].iloc[::2]))].reset_index(drop=True)  # 10 m
    sign_ahead = np.ceil((kept["file"].str[1:5].astype(int) * 5.0 - 50.0) / 60.0).astype(int)  # 5 m/frame
    height = kept["y2"] - kept["y1"]
    nearest_of_small = [g.index[height[g.index].argmax()] for k, g in kept.groupby(sign_ahead) if small[k]]
    kept = kept.drop(index=nearest_of_small)  # the small signs: two sightings each, the others three
    obs_out, signs = fuse(project_detections(frames, _scaled_boxes(kept, 0.03, rng), CAT, CAMERA), CAT, CFG)
    assert fusion_counts(obs_out, signs)["distance_noise_factor"] == 0.5
    error = np.array(
        [
            geodesic_distance_m(t.lat, t.lon, signs.geometry.y, signs.geometry.x).min()
            for t in truth.itertuples()
        ]
    )
    assert (error[small] < 2.0).sum() >= 4  # of 6 (the configured noise's pick: none, all ~10 m off)
    assert np.median(error[~small]) < 0.5


def test_a_tour_of_small_signs_raises_their_prior_and_others_keep_it() -> None:
    # every sign the catalogue's size: the pick's prior stays (its soft likelihoods under-count small signs)
    obs, truth = _noisy_ride(heading_sd_deg=1.0, size_sd=0.03)
    _, signs = fuse(obs, CAT, CFG)
    np.testing.assert_allclose(signs.attrs["size_class_shares"], [0.6, 0.2, 0.2], atol=1e-3)
    # ... while the radius's shares, under the noise the tour measured, find the sizes as they are
    assert signs.attrs["size_class_mixture_shares"][0] > 0.9
    # a route of small (size-class-1, 420 mm) signs: its share raised, the signs placed at their size
    obs, truth = _noisy_ride(heading_sd_deg=1.0, size_sd=0.03, width_m=0.42, height_m=0.42)
    obs_out, signs = fuse(obs, CAT, CFG)
    _, general = fuse(obs, CAT, dataclasses.replace(CFG, min_size_class_signs=0))
    assert signs.attrs["size_class_shares"][1] > 0.7 and general.attrs["size_class_shares"] is None
    assert signs.attrs["size_class_mixture_shares"][1] > 0.9
    assert fusion_counts(obs_out, signs)["signs_of_another_size_class"] >= 28
    assert np.median(_errors(signs, truth)) < 0.5
    assert signs["accuracy_m"].median() <= general["accuracy_m"].median()


def test_sightings_that_tell_the_size_class_apart_leave_no_size_doubt_in_the_radius() -> None:
    # quiet sightings (1°, 3 % against the configured 3°, 10 %): their measured noise says the class
    # is certain, so the radius is the one-class radius; the configured noise's posterior kept 4 % more
    obs, truth = _noisy_ride(heading_sd_deg=1.0, size_sd=0.03)
    _, signs = fuse(obs, CAT, CFG)
    _, one_class = fuse(obs, CAT, dataclasses.replace(CFG, other_size_share=0.0))
    assert signs.attrs["ray_noise_check"]["applied"]
    assert signs["accuracy_m"].median() == pytest.approx(one_class["accuracy_m"].median(), rel=0.01)
    np.testing.assert_allclose(_errors(signs, truth), _errors(one_class, truth), atol=1e-6)


def _low_false_box(frames: pd.DataFrame, file_index: int) -> pd.DataFrame:
    """One DE:240 box 19 px high far below the image centre: 35 m away by its size, so ~7 m under a level
    camera (a false box on the road, as on GTSDB photo 00596 in benchmarks/tours)."""
    file = frames["file"].iloc[file_index]
    return pd.DataFrame([(file, "DE:240", 0.95, 900.0, 570.0, 919.0, 589.0)], columns=DETECTION_COLUMNS)


@pytest.mark.parametrize("pitch_deg", [0.0, 6.0, -4.0])
def test_the_camera_pitch_is_measured_and_a_sign_below_the_road_is_not_mapped(pitch_deg: float) -> None:
    signs = [TrueSign("DE:237", 50.0 + 45.0 * k, (-1) ** k * 4.0, above_m=1.2 + 0.2 * k) for k in range(4)]
    frames, detections, _ = ride(signs, pitch_deg=pitch_deg)
    # the tilt moves the false box too: it sits where a level camera would see it ~7 m under itself
    false_box = _low_false_box(frames, 5)
    shift_px = CAMERA.image_width_px / (2 * np.tan(np.radians(30.0))) * np.tan(np.radians(pitch_deg))  # type: ignore[operator]
    false_box[["y1", "y2"]] += shift_px
    obs = project_detections(frames, pd.concat([detections, false_box], ignore_index=True), CAT, CAMERA)
    obs_out, fused = fuse(obs, CAT, CFG)
    counts = fusion_counts(obs_out, fused)
    assert counts["camera_pitch_deg"] == {"": pytest.approx(pitch_deg, abs=0.3)}  # no tour column
    assert sorted(fused["traffic_sign"]) == ["DE:237"] * 4
    assert counts["signs_at_implausible_height"] == 1
    assert obs_out.loc[obs_out["traffic_sign"] == "DE:240", "sign_id"].item() == -1
    assert obs_out.loc[obs_out["traffic_sign"] == "DE:240", "not_mapped"].item() == "implausible_height"
    assert obs_out.loc[obs_out["sign_id"] >= 0, "not_mapped"].isna().all()
    # without the check the false box is a sign
    _, unchecked = fuse(obs, CAT, LocalizeConfig(min_sign_height_m=-np.inf))
    assert sorted(unchecked["traffic_sign"]) == ["DE:237"] * 4 + ["DE:240"]


def test_the_papers_projection_reads_the_same_pitch() -> None:
    # its range is the depth along the axis (depth as range): fusion must not shorten it again by the
    # cosine of the off-axis angle, or the signs' climb in the image reads another pitch
    # (signs 10 m to the side, seen well off-axis: the double cosine read 5.65 degrees)
    signs = [TrueSign("DE:237", 50.0 + 45.0 * k, (-1) ** k * 10.0, above_m=1.2 + 0.2 * k) for k in range(4)]
    frames, detections, _ = ride(signs, pitch_deg=6.0)
    paper = LocalizeConfig(projection="paper")
    obs = project_detections(frames, detections, CAT, CAMERA, projection="paper")
    pitch = fusion_counts(*fuse(obs, CAT, paper))["camera_pitch_deg"][""]
    assert pitch == pytest.approx(6.0, abs=0.1)


def test_a_phone_knocked_in_its_mount_mid_ride_keeps_its_far_single_views() -> None:
    # level for five signs, then tilted 9 degrees up for four more and a sign seen once at 35 m: read
    # with the ride's pitch (level, the majority) that sign would hang 4 m under the camera
    posts = [TrueSign("DE:237", 40.0 + 45.0 * k, 4.0) for k in range(5)]
    level, level_boxes, _ = ride(posts, length_m=260.0)
    later = [TrueSign("DE:237", 40.0 + 45.0 * k, 4.0) for k in range(4)] + [TrueSign("DE:240", 230.0, 4.0)]
    start = (float(level["lat"].iloc[-1]), float(level["lon"].iloc[-1]) + 0.001)
    tilted, tilted_boxes, _ = ride(
        later, length_m=260.0, pitch_deg=9.0, prefix="g", start=start, start_time_s=1.7e9 + 600.0
    )
    once = tilted_boxes.loc[tilted_boxes["class"] == "DE:240"]
    depth = 230.0 - 5.0 * once["file"].str[1:5].astype(int)
    tilted_boxes = pd.concat(
        [tilted_boxes.loc[tilted_boxes["class"] != "DE:240"], once.loc[[(depth - 35).abs().idxmin()]]]
    )
    frames = pd.concat([level, tilted], ignore_index=True)
    obs = project_detections(frames, pd.concat([level_boxes, tilted_boxes], ignore_index=True), CAT, CAMERA)
    obs_out, fused = fuse(obs, CAT, CFG)
    assert sorted(fused["traffic_sign"]) == ["DE:237"] * 9 + ["DE:240"]
    assert fusion_counts(obs_out, fused)["signs_at_implausible_height"] == 0


def test_an_unmeasured_pitch_keeps_a_low_sign_the_tilt_could_explain() -> None:
    # one true sign: no pitch to measure, and a camera tilted 10 degrees down would see a sign at the
    # camera's height where the false box is; a box lower still is dropped
    frames, detections, _ = ride([TrueSign("DE:237", 80.0, 4.0)])
    low = _low_false_box(frames, 5)
    lower = _low_false_box(frames, 9).assign(y1=690.0, y2=709.0)
    obs = project_detections(frames, pd.concat([detections, low, lower], ignore_index=True), CAT, CAMERA)
    obs_out, fused = fuse(obs, CAT, CFG)
    assert fusion_counts(obs_out, fused)["camera_pitch_deg"] == {"": None}
    assert sorted(fused["traffic_sign"]) == ["DE:237", "DE:240"]
    assert fusion_counts(obs_out, fused)["signs_at_implausible_height"] == 1


def test_observations_without_heights_are_fused_without_the_check() -> None:
    frames, detections, _ = ride([TrueSign("DE:237", 80.0, 4.0)])
    obs = project_detections(frames, pd.concat([detections, _low_false_box(frames, 5)]), CAT, CAMERA)
    _, fused = fuse(obs.drop(columns="above_camera_m"), CAT, CFG)  # e.g. observations of an older run
    assert sorted(fused["traffic_sign"]) == ["DE:237", "DE:240"]


def test_an_accuracy_of_zero_or_inf_in_observations_is_unknown() -> None:
    """Observations read from a file may hold accuracies ingest would have masked: the fit divided by 0."""
    obs, _ = _observe([TrueSign("DE:240", 60.0, 4.0)])
    _, unknown = fuse(obs.assign(gps_accuracy_m=np.nan), CAT, CFG)
    for bad in (0.0, np.inf, -2.0):
        _, signs = fuse(obs.assign(gps_accuracy_m=bad), CAT, CFG)
        pd.testing.assert_frame_equal(signs, unknown)


def test_the_height_check_reads_a_small_sign_at_its_own_size() -> None:
    """A 420 mm sign is 0.7x as far as its box says at the catalogue's 600 mm, and its height above the
    camera 0.7x too: read at the catalogue's size it had looked 1.43x higher (here: above the limit)."""
    small = TrueSign("DE:240", 60.0, 4.0, width_m=0.42, height_m=0.42, above_m=2.2)  # centre 1.99 m up
    obs, _ = _observe([small])
    cfg = LocalizeConfig(max_sign_height_m=2.4, unknown_pitch_deg=0.0)  # a level camera, known
    fused, signs = fuse(obs, CAT, cfg)
    assert len(signs) == 1 and signs.attrs["implausible_height"] == 0
    assert fusion_counts(fused, signs)["signs_of_another_size_class"] == 1
