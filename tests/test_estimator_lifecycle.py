"""The estimator's time and track lifecycle: late measurements re-run, restarts that need
persistent inconsistency, and tracks started from several detections."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimator import (
    CameraMeasurement,
    ConstantVelocityModel,
    EstimatorParams,
    NeighbourEstimator,
    UpdateOutcome,
    measurement,
)
from companion.track_start import Detection, fit_track_start

RANGE_STD = 0.05
ANGLE_STD = 0.005
OBSERVER = ((0.0, 0.0, 0.0), 0.0, 0.0)


def detection(t: float, target: tuple[float, float, float], rng: np.random.Generator | None = None):
    r, az, el = measurement(target, OBSERVER[0], OBSERVER[1], OBSERVER[2])
    if rng is not None:
        r += rng.normal(0, RANGE_STD)
        az += rng.normal(0, ANGLE_STD)
        el += rng.normal(0, ANGLE_STD)
    return CameraMeasurement(t, r, az, el, RANGE_STD, ANGLE_STD)


def target_at(t: float) -> tuple[float, float, float]:
    """A neighbour 8 m ahead, crossing at 1.5 m/s east and climbing at 0.5 m/s."""
    return (8.0, -3.0 + 1.5 * t, -0.5 * t)


def estimator(**params: float) -> NeighbourEstimator:
    return NeighbourEstimator(ConstantVelocityModel(2.0), EstimatorParams(**params))  # type: ignore[arg-type]


def test_a_late_measurement_is_used_as_if_it_had_come_in_order() -> None:
    rng = np.random.default_rng(3)
    frames = [detection(0.01 * k, target_at(0.01 * k), rng) for k in range(40)]
    in_order = estimator(rerun_window_s=0.5)
    for m in frames:
        in_order.update(m, *OBSERVER)
    shuffled = estimator(rerun_window_s=0.5)
    order = list(range(40))
    # frames 20..29 come in reverse, as a link with jitter delivers them
    order[20:30] = order[20:30][::-1]
    outcomes = [shuffled.update(frames[k], *OBSERVER) for k in order]
    counters = shuffled.counters
    assert counters.out_of_sequence == 0
    assert counters.rerun == 9  # all but the newest of the reversed ten came late
    assert UpdateOutcome.OUT_OF_SEQUENCE not in outcomes
    a, b = in_order.estimate(), shuffled.estimate()
    assert a is not None and b is not None
    assert b.time_s == a.time_s
    np.testing.assert_allclose(b.state, a.state, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.covariance, a.covariance, rtol=0, atol=1e-12)


def test_without_a_rerun_window_a_late_measurement_is_dropped() -> None:
    e = estimator()
    for t in (0.0, 0.02, 0.01):
        outcome = e.update(detection(t, target_at(t)), *OBSERVER)
    assert outcome is UpdateOutcome.OUT_OF_SEQUENCE
    assert e.counters.out_of_sequence == 1 and e.counters.rerun == 0


def test_a_measurement_older_than_the_window_is_dropped() -> None:
    e = estimator(rerun_window_s=0.05)
    for k in range(20):
        e.update(detection(0.01 * k, target_at(0.01 * k)), *OBSERVER)
    assert e.update(detection(0.1, target_at(0.1)), *OBSERVER) is UpdateOutcome.OUT_OF_SEQUENCE
    assert e.update(detection(0.17, target_at(0.17)), *OBSERVER) is UpdateOutcome.ACCEPTED
    assert e.counters.rerun == 1


def tracked_for_0_3_s() -> tuple[NeighbourEstimator, float]:
    """A track restarted only by 5 rejections spanning 0.3 s, fed 30 good detections; the
    next image time."""
    e = estimator(max_consecutive_rejections=5, restart_window_s=0.3)
    for k in range(30):
        e.update(detection(0.01 * k, target_at(0.01 * k)), *OBSERVER)
    return e, 0.30


def test_a_burst_of_rejections_shorter_than_the_window_does_not_restart() -> None:
    e, t = tracked_for_0_3_s()
    # 20 wild detections (0.2 s): every one rejected, and no restart
    for _ in range(20):
        assert e.update(detection(t, (2.0, 5.0, 1.0)), *OBSERVER) is UpdateOutcome.REJECTED
        t += 0.01
    assert e.update(detection(t, target_at(t)), *OBSERVER) is UpdateOutcome.ACCEPTED
    assert e.counters.reinitialisations == 0


def test_persistent_inconsistency_restarts_once_it_spans_the_window() -> None:
    e, t = tracked_for_0_3_s()
    moved = (2.0, 5.0, 1.0)  # the neighbour is elsewhere for good
    outcomes = []
    for _ in range(40):
        outcomes.append(e.update(detection(t, moved), *OBSERVER))
        t += 0.01
    first_restart = outcomes.index(UpdateOutcome.INITIALISED)
    assert first_restart == 31  # rejections at 0.30..0.60 s span 0.3 s; the next starts
    assert e.counters.reinitialisations == 1
    estimate = e.estimate()
    assert estimate is not None
    np.testing.assert_allclose(estimate.pos_ned_m, moved, atol=0.1)


def test_a_track_starts_from_several_detections_with_their_velocity() -> None:
    rng = np.random.default_rng(7)
    e = estimator(start_detections=10, start_span_s=0.09, initial_velocity_std_m_s=3.0)
    outcomes = [
        e.update(detection(0.01 * k, target_at(0.01 * k), rng), *OBSERVER) for k in range(10)
    ]
    assert outcomes[:9] == [UpdateOutcome.STARTING] * 9
    assert outcomes[9] is UpdateOutcome.INITIALISED
    estimate = e.estimate()
    assert estimate is not None and estimate.time_s == pytest.approx(0.09)
    vel_std = np.sqrt(np.diag(estimate.covariance)[3:6])
    assert np.all(vel_std < 1.5)  # a measured velocity, not the 3 m/s prior
    error = np.asarray(estimate.vel_ned_m_s) - (0.0, 1.5, -0.5)
    # consistent: the error lies within 4 sigma of what the fit claims, per axis
    assert np.all(np.abs(error) < 4 * vel_std)


def test_the_fit_recovers_a_straight_line_exactly_without_noise() -> None:
    cov = np.eye(3) * 1e-4
    detections = [Detection(0.02 * k, target_at(0.02 * k), cov) for k in range(6)]
    start = fit_track_start(list(reversed(detections)), velocity_prior_std_m_s=1e6)
    np.testing.assert_allclose(start.pos_ned_m, target_at(0.1), atol=1e-9)
    np.testing.assert_allclose(start.vel_ned_m_s, (0.0, 1.5, -0.5), atol=1e-6)
    # the velocity's variance is sigma^2 / sum((t - mean)^2) for a line fit
    times = np.array([0.02 * k for k in range(6)])
    expected = 1e-4 / np.sum((times - times.mean()) ** 2)
    assert start.covariance[4, 4] == pytest.approx(expected, rel=1e-6)


def test_one_detection_starts_at_zero_velocity_as_the_paper_filter() -> None:
    e = estimator(initial_velocity_std_m_s=3.0)
    assert e.update(detection(0.0, target_at(0.0)), *OBSERVER) is UpdateOutcome.INITIALISED
    estimate = e.estimate()
    assert estimate is not None
    assert estimate.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert np.diag(estimate.covariance)[3:6] == pytest.approx([9.0, 9.0, 9.0])


def test_pose_variance_widens_the_gate() -> None:
    wrong_by = 0.05  # rad of azimuth: 10 sigma of the camera
    tight, widened = estimator(), estimator()
    for e in (tight, widened):
        for k in range(30):
            e.update(detection(0.01 * k, target_at(0.01 * k)), *OBSERVER)
    t = 0.30
    r, az, el = measurement(target_at(t), *OBSERVER)
    off = CameraMeasurement(t, r, az + wrong_by, el, RANGE_STD, ANGLE_STD)
    assert tight.update(off, *OBSERVER) is UpdateOutcome.REJECTED
    variance = (0.0, wrong_by**2, wrong_by**2)
    assert widened.update(off, *OBSERVER, pose_variance=variance) is UpdateOutcome.ACCEPTED


@pytest.mark.parametrize(
    "params",
    [
        {"start_detections": 0},
        {"rerun_window_s": -0.1},
        {"restart_window_s": math.nan},
        {"start_span_s": 1.0, "start_window_s": 0.5},
    ],
)
def test_impossible_lifecycle_parameters_are_refused(params: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        EstimatorParams(**params)  # type: ignore[arg-type]
