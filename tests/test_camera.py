"""Camera model: hand-computed geometry, field of view, range limits and occlusion, noise."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from pydantic import ValidationError

from sitl_plant import camera as camera_module
from sitl_plant.camera import (
    FrameCounts,
    Visible,
    camera_frame,
    true_bearings,
    visible_pairs_array,
    visible_pairs_python,
)
from sitl_plant.config import CameraConfig, OcclusionConfig, PlantConfig
from sitl_plant.core import PlantCore
from sitl_plant.history import StateHistory

NOISELESS = CameraConfig(range_sigma_m=0.0, angle_sigma_rad=0.0)
OCCLUSION_ON = {"occlusion": OcclusionConfig(enabled=True)}
OCCLUDING = NOISELESS.model_copy(update=OCCLUSION_ON)
"""Body radius 0.5 m."""

Geometry = Callable[[np.ndarray, CameraConfig], Visible]
BOTH_GEOMETRIES = pytest.mark.parametrize(
    "geometry", [visible_pairs_python, visible_pairs_array], ids=["python", "numpy"]
)


def fleet(*uavs: tuple[float, ...]) -> np.ndarray:
    """Rows [x, y, z, v, chi, gamma]; short rows are padded with v = 1, chi = gamma = 0."""
    return np.array([list(u) + [1.0, 0.0, 0.0][len(u) - 3 :] for u in uavs], dtype=float)


def bearing(observer: tuple[float, ...], target: tuple[float, ...]) -> tuple[float, float, float]:
    r, az, el = true_bearings(fleet(observer, target))
    return float(r[0, 1]), float(az[0, 1]), float(el[0, 1])


@pytest.mark.parametrize(
    ("target", "expected"),
    [
        ((10.0, 0.0, 0.0), (10.0, 0.0, 0.0)),  # ahead
        ((0.0, 5.0, 0.0), (5.0, math.pi / 2, 0.0)),  # right wing
        ((0.0, -5.0, 0.0), (5.0, -math.pi / 2, 0.0)),  # left wing
        ((-4.0, 0.0, 0.0), (4.0, math.pi, 0.0)),  # behind
        ((3.0, 0.0, -4.0), (5.0, 0.0, math.atan2(4.0, 3.0))),  # ahead and above
        ((3.0, 0.0, 4.0), (5.0, 0.0, -math.atan2(4.0, 3.0))),  # ahead and below
    ],
)
def test_geometry_flying_north_level(
    target: tuple[float, float, float], expected: tuple[float, float, float]
) -> None:
    assert bearing((0.0, 0.0, 0.0), target) == pytest.approx(expected, abs=1e-12)


def test_geometry_turned_and_pitched_observer() -> None:
    east, climbing_30 = math.pi / 2, math.radians(30)
    # Flying east, a target to the north is on the left wing.
    assert bearing((0, 0, 0, 1, east, 0), (7.0, 0.0, 0.0)) == pytest.approx(
        (7.0, -math.pi / 2, 0.0), abs=1e-12
    )
    # Climbing at 30 deg, a target straight ahead on the horizon is 30 deg below the nose.
    assert bearing((0, 0, 0, 1, 0, climbing_30), (10.0, 0.0, 0.0)) == pytest.approx(
        (10.0, 0.0, -climbing_30), abs=1e-12
    )
    # ... and one along the flight path is dead ahead.
    along = (10 * math.cos(climbing_30), 0.0, -10 * math.sin(climbing_30))
    assert bearing((0, 0, 0, 1, 0, climbing_30), along) == pytest.approx(
        (10.0, 0.0, 0.0), abs=1e-12
    )


def detections_of(camera: CameraConfig, *uavs: tuple[float, ...]) -> tuple[list, object]:
    return camera_frame(fleet(*uavs), camera, np.random.default_rng(0))


def test_field_of_view_edges() -> None:
    camera = NOISELESS.model_copy(
        update={"fov_azimuth_half_deg": 60.0, "fov_elevation_half_deg": 20.0}
    )
    inside_az, outside_az = math.radians(59.5), math.radians(60.5)
    inside_el, outside_el = math.radians(19.5), math.radians(20.5)
    observer = (0.0, 0.0, 0.0)
    targets = [
        (10 * math.cos(inside_az), 10 * math.sin(inside_az), 0.0),
        (10 * math.cos(outside_az), -10 * math.sin(outside_az), 0.0),
        (10 * math.cos(inside_el), 0.0, -10 * math.sin(inside_el)),
        (10 * math.cos(outside_el), 0.0, 10 * math.sin(outside_el)),
    ]
    for target, seen in zip(targets, [True, False, True, False], strict=True):
        detections, counts = detections_of(camera, observer, target)
        mine = [d for d in detections if d.observer == 0]
        assert bool(mine) is seen, target
        # The target (flying north too) sees the observer behind it: outside a 60 deg cone.
        assert counts.outside_fov == (1 if seen else 2)


def test_range_limits() -> None:
    camera = NOISELESS.model_copy(update={"range_min_m": 0.3, "range_max_m": 100.0})
    for distance, seen in [(0.29, False), (0.31, True), (99.9, True), (100.1, False)]:
        detections, counts = detections_of(camera, (0.0, 0.0, 0.0), (distance, 0.0, 0.0))
        assert len(detections) == (2 if seen else 0), distance
        assert counts.outside_range == (0 if seen else 2)


def test_noise_statistics_match_the_configured_sigmas() -> None:
    camera = CameraConfig(range_sigma_m=0.05, angle_sigma_rad=0.005)
    states = fleet((0.0, 0.0, 0.0), (6.0, 8.0, -2.0))
    truth = true_bearings(states)
    rng = np.random.default_rng(1)
    samples = np.array(
        [
            (d.range_m, d.azimuth_rad, d.elevation_rad)
            for _ in range(4000)
            for d in camera_frame(states, camera, rng)[0]
            if d.observer == 0
        ]
    )
    errors = samples - np.array([truth[0][0, 1], truth[1][0, 1], truth[2][0, 1]])
    assert errors.mean(axis=0) == pytest.approx([0, 0, 0], abs=4 * 0.05 / math.sqrt(4000))
    assert errors.std(axis=0) == pytest.approx([0.05, 0.005, 0.005], rel=0.05)


def test_dropout_probability_and_counts() -> None:
    camera = NOISELESS.model_copy(update={"dropout_probability": 0.3})
    rng = np.random.default_rng(2)
    states = fleet((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (0.0, 5.0, 0.0))
    kept = dropped = 0
    for _ in range(2000):
        detections, counts = camera_frame(states, camera, rng)
        kept += len(detections)
        dropped += counts.dropped  # type: ignore[attr-defined]
    assert kept + dropped == 2000 * 6
    assert dropped / (kept + dropped) == pytest.approx(0.3, abs=0.02)


def test_same_seed_same_frames() -> None:
    camera = CameraConfig(dropout_probability=0.1)
    states = fleet((0.0, 0.0, 0.0), (5.0, 1.0, 0.0), (2.0, 5.0, -1.0))
    a = [camera_frame(states, camera, np.random.default_rng(7))[0] for _ in range(3)]
    b = [camera_frame(states, camera, np.random.default_rng(7))[0] for _ in range(3)]
    assert a == b


def test_history_interpolates_between_steps_and_holds_before_the_start() -> None:
    history = StateHistory(dt_s=0.01, latency_s=0.004)
    s0 = fleet((0.0, 0.0, 0.0, 2.0, 0.0, 0.0))
    s1 = fleet((0.02, 0.0, 0.0, 2.0, 0.0, 0.0))
    history.push(0, s0)
    history.push(1, s1)
    assert history.at(0.006)[0, 0] == pytest.approx(0.012, abs=1e-12)  # exact for uniform motion
    assert history.at(-0.004)[0, 0] == 0.0
    with pytest.raises(ValueError, match="after the last step"):
        history.at(0.02)


def random_fleet(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 12))
    return np.column_stack(
        [
            rng.uniform(-6, 6, (n, 3)),
            rng.uniform(0, 3, n),
            rng.uniform(-4, 4, n),
            rng.uniform(-1, 1, n),
        ]
    )


AGREEMENT_CAMERA = CameraConfig(
    fov_azimuth_half_deg=70.0, fov_elevation_half_deg=40.0, range_max_m=7.0
)
AGREEMENT_OCCLUDING = CameraConfig(
    fov_azimuth_half_deg=120.0,
    fov_elevation_half_deg=60.0,
    range_min_m=1.0,
    range_max_m=9.0,
    occlusion=OcclusionConfig(enabled=True, body_radius_m=1.5),
)
"""Wider: these fleets have more occlusions (the test after next)."""


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize(
    ("camera", "chunk"),
    [(AGREEMENT_CAMERA, None), (AGREEMENT_OCCLUDING, None), (AGREEMENT_OCCLUDING, 1)],
    ids=["no-occlusion", "occlusion", "occlusion-one-observer-at-a-time"],
)
def test_plain_python_and_numpy_geometry_agree(
    seed: int, camera: CameraConfig, chunk: int | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    if chunk is not None:
        monkeypatch.setattr(camera_module, "OCCLUSION_CHUNK_ELEMENTS", chunk)
    states = random_fleet(seed)
    py = visible_pairs_python(states, camera)
    np_ = visible_pairs_array(states, camera)
    assert (py.outside_fov, py.outside_range, py.occluded) == (
        np_.outside_fov,
        np_.outside_range,
        np_.occluded,
    )
    assert [p[:2] for p in py.pairs] == [p[:2] for p in np_.pairs]
    assert np.allclose([p[2:] for p in py.pairs], [p[2:] for p in np_.pairs], atol=1e-12)


def test_the_agreement_fleets_have_occlusions() -> None:
    occluded = [
        visible_pairs_python(random_fleet(s), AGREEMENT_OCCLUDING).occluded for s in range(20)
    ]
    assert sum(o > 0 for o in occluded) >= 10, occluded


# -- field of view edges and occlusion, both geometries ---------------------------------


def seen_by_first(visible: Visible) -> list[int]:
    return [j for i, j, *_ in visible.pairs if i == 0]


@BOTH_GEOMETRIES
def test_a_neighbour_exactly_on_the_field_of_view_edge_is_seen(geometry: Geometry) -> None:
    # 45 deg: atan2(10, 10) is math.radians(45) to the bit, and both geometries compute
    # these body coordinates exactly (chi = gamma = 0).
    camera = NOISELESS.model_copy(
        update={"fov_azimuth_half_deg": 45.0, "fov_elevation_half_deg": 45.0}
    )
    assert math.atan2(10.0, 10.0) == math.radians(45.0)
    beyond = 10.0 * (1 + 1e-12)
    for target, seen in [
        ((10.0, 10.0, 0.0), True),  # azimuth 45 deg right
        ((10.0, -beyond, 0.0), False),  # just beyond, left
        ((10.0, 0.0, -10.0), True),  # elevation 45 deg up
        ((10.0, 0.0, beyond), False),  # just beyond, down
    ]:
        visible = geometry(fleet((0.0, 0.0, 0.0), target), camera)
        assert seen_by_first(visible) == ([1] if seen else []), target
        # The target (flying north too) sees the observer behind it: outside the cone.
        assert visible.outside_fov == (1 if seen else 2), target


IN_A_LINE = fleet((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (10.0, 0.0, 0.0))


@BOTH_GEOMETRIES
def test_a_neighbour_behind_a_nearer_one_is_occluded(geometry: Geometry) -> None:
    # From either end the middle UAV hides the far one; the middle one sees both ends
    # (at equal range, in opposite directions).
    visible = geometry(IN_A_LINE, OCCLUDING)
    assert [p[:2] for p in visible.pairs] == [(0, 1), (1, 0), (1, 2), (2, 1)]
    assert (visible.outside_fov, visible.outside_range, visible.occluded) == (0, 0, 2)


@BOTH_GEOMETRIES
@pytest.mark.parametrize("axis", ["sideways", "up"])
def test_the_nearer_ones_angular_radius_is_the_edge_of_its_cover(
    geometry: Geometry, axis: str
) -> None:
    # UAV 1 at 4 m, body radius 0.5 m, covers asin(0.125) = 7.2 deg about its direction
    # (its own range's: the hidden one's, 10 m, would give 2.9 deg).
    edge = math.asin(0.5 / 4.0)
    for angle, covered in [(0.995 * edge, True), (1.005 * edge, False), (0.5 * edge, True)]:
        along, off = 10.0 * math.cos(angle), 10.0 * math.sin(angle)
        far = (along, off, 0.0) if axis == "sideways" else (along, 0.0, -off)
        visible = geometry(fleet((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), far), OCCLUDING)
        assert seen_by_first(visible) == ([1] if covered else [1, 2]), angle


@BOTH_GEOMETRIES
def test_neighbours_at_equal_range_never_hide_each_other(geometry: Geometry) -> None:
    # Side by side 0.4 m apart at 10 m: 2.3 deg apart, inside each other's 2.9 deg.
    side_by_side = fleet((0.0, 0.0, 0.0), (10.0, 0.2, 0.0), (10.0, -0.2, 0.0))
    assert seen_by_first(geometry(side_by_side, OCCLUDING)) == [1, 2]
    # In the same direction: at the same place.
    same_place = fleet((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (10.0, 0.0, 0.0))
    assert seen_by_first(geometry(same_place, OCCLUDING)) == [1, 2]


@BOTH_GEOMETRIES
def test_a_blocker_outside_the_field_of_view_or_the_range_still_hides(geometry: Geometry) -> None:
    # Field of view +-30 deg. UAV 1 at 35 deg and 1 m (outside it) covers 30 deg about
    # its direction: UAV 2 at 20 deg and 10 m (inside it) is hidden.
    narrow = NOISELESS.model_copy(update={"fov_azimuth_half_deg": 30.0})
    a1, a2 = math.radians(35.0), math.radians(20.0)
    states = fleet(
        (0.0, 0.0, 0.0),
        (math.cos(a1), math.sin(a1), 0.0),
        (10 * math.cos(a2), 10 * math.sin(a2), 0.0),
    )
    assert seen_by_first(geometry(states, narrow)) == [2]
    assert seen_by_first(geometry(states, narrow.model_copy(update=OCCLUSION_ON))) == []
    # UAV 1 at 0.2 m, inside the body radius and the 0.3 m minimum range, hides the
    # whole half-space ahead (its angular radius is capped at 90 deg), not UAV 3 behind.
    states = fleet((0.0, 0.0, 0.0), (0.2, 0.0, 0.0), (10.0, 9.0, -3.0), (-10.0, 0.0, 0.0))
    assert seen_by_first(geometry(states, NOISELESS)) == [2, 3]
    assert seen_by_first(geometry(states, OCCLUDING)) == [3]


def test_outcomes_are_counted_by_their_first_cause() -> None:
    # Out of range before out of the field of view, out of the field of view before
    # occluded, occluded before dropped: UAV 3 is 200 m away on the right wing (outside
    # a +-60 deg field of view too); UAV 0 is behind UAV 1 from UAV 2, and behind UAV 2.
    camera = OCCLUDING.model_copy(update={"fov_azimuth_half_deg": 60.0, "dropout_probability": 0.5})
    states = np.vstack([IN_A_LINE, fleet((0.0, 200.0, 0.0))])
    rng = np.random.default_rng(3)
    dropped = 0
    for _ in range(200):
        reference = np.random.default_rng()
        reference.bit_generator.state = rng.bit_generator.state
        detections, counts = camera_frame(states, camera, rng)
        # 0 sees 1 (and 2 behind it); 1 sees 2 ahead, 0 behind is outside; 2 sees both behind.
        expected = FrameCounts(detected=0, outside_fov=3, outside_range=6, occluded=1, dropped=0)
        assert counts._replace(detected=0, dropped=0) == expected
        assert counts.detected + counts.dropped == 2
        assert {(d.observer, d.detected) for d in detections} <= {(0, 1), (1, 2)}
        # The dropout draws are the two pairs' only: then the noise of those kept.
        reference.random(2)
        reference.standard_normal(3 * counts.detected)
        assert reference.bit_generator.state == rng.bit_generator.state
        dropped += counts.dropped
    assert 150 < dropped < 250


def test_disabled_occlusion_changes_nothing() -> None:
    camera = CameraConfig(dropout_probability=0.2)
    disabled = camera.model_copy(
        update={"occlusion": OcclusionConfig(enabled=False, body_radius_m=3.0)}
    )
    enabled = camera.model_copy(
        update={"occlusion": OcclusionConfig(enabled=True, body_radius_m=3.0)}
    )
    hid = 0
    for seed in range(10):
        states = np.vstack([random_fleet(seed), random_fleet(seed + 100)])  # 4 to 22 UAVs
        runs = []
        for config in (camera, disabled, enabled):
            rng = np.random.default_rng(seed)
            runs.append((camera_frame(states, config, rng), rng.bit_generator.state))
        (default, default_rng), (off, off_rng), ((_, on_counts), _) = runs
        assert off == default and off_rng == default_rng
        assert default[1].occluded == 0
        hid += on_counts.occluded
    assert hid > 0  # the same fleets with occlusion on
    assert CameraConfig().occlusion == OcclusionConfig(enabled=False, body_radius_m=0.5)


@pytest.mark.parametrize(
    "occlusion",
    [{"body_radius_m": 0.0}, {"body_radius_m": -1.0}, {"body_radius_m": math.inf}, {"radius": 1.0}],
)
def test_an_impossible_occlusion_is_refused(occlusion: dict[str, float]) -> None:
    with pytest.raises(ValidationError, match="occlusion"):
        CameraConfig.model_validate({"occlusion": occlusion})


def test_the_plant_counts_occluded_pairs() -> None:
    vehicles = [
        {
            "sysid": i + 1,
            "initial": {"pos_ned_m": (3.0 * i, 0.0, -10.0), "v_m_s": 2.0},
            "link": {"port": 30000 + i},
            "camera_to": {"port": 31000 + i},
        }
        for i in range(3)
    ]
    config = PlantConfig.model_validate(
        {
            "name": "test",
            "dt_s": 0.01,
            "duration_s": 1.0,
            "seed": 0,
            "vehicles": tuple(vehicles),
            "camera": {"occlusion": {"enabled": True}},
        }
    )
    core = PlantCore(config)
    core.start()
    for frames in (1, 2):  # one at the start, one a step at 100 Hz
        plant = core.counters_dict()["plant"]
        assert isinstance(plant, dict)
        # In a line north: the middle UAV hides each end from the other.
        assert (plant["camera_detections"], plant["camera_occluded"]) == (4 * frames, 2 * frames)
        core.step()
