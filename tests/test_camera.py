"""Camera model: hand-computed geometry, field of view and range limits, noise statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_plant.camera import (
    camera_frame,
    true_bearings,
    visible_pairs_array,
    visible_pairs_python,
)
from sitl_plant.config import CameraConfig
from sitl_plant.history import StateHistory

NOISELESS = CameraConfig(range_sigma_m=0.0, angle_sigma_rad=0.0)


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


@pytest.mark.parametrize("seed", range(20))
def test_plain_python_and_numpy_geometry_agree(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 12))
    states = np.column_stack(
        [
            rng.uniform(-6, 6, (n, 3)),
            rng.uniform(0, 3, n),
            rng.uniform(-4, 4, n),
            rng.uniform(-1, 1, n),
        ]
    )
    camera = CameraConfig(fov_azimuth_half_deg=70.0, fov_elevation_half_deg=40.0, range_max_m=7.0)
    py_pairs, py_fov, py_range = visible_pairs_python(states, camera)
    np_pairs, np_fov, np_range = visible_pairs_array(states, camera)
    assert (py_fov, py_range) == (np_fov, np_range)
    assert [p[:2] for p in py_pairs] == [p[:2] for p in np_pairs]
    assert np.allclose([p[2:] for p in py_pairs], [p[2:] for p in np_pairs], atol=1e-12)
