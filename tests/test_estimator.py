"""The neighbour EKF: camera geometry, Jacobians, consistency, latency, gating."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.stats import chi2

from companion.estimator import (
    NIS_GATE_3DOF_999,
    CameraMeasurement,
    ConstantVelocityModel,
    EstimatorParams,
    NeighbourEstimator,
    UpdateOutcome,
    inverse_measurement,
    measurement,
    measurement_jacobian,
)
from mavlink_dialect.telemetry import wrap_pi

Vec3 = tuple[float, float, float]
FloatArray = npt.NDArray[np.float64]

RANGE_STD = 0.05
ANGLE_STD = 0.005
FRAME_S = 0.01
LATENCY_S = 0.004
SIGMA_A = 0.5
ORIGIN = (0.0, 0.0, 0.0)

coordinate = st.floats(-30.0, 30.0)
angle = st.floats(-math.pi, math.pi)
pitch = st.floats(-1.4, 1.4)


def velocity_axes(chi: float, gamma: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    cc, sc, cg, sg = math.cos(chi), math.sin(chi), math.cos(gamma), math.sin(gamma)
    return (
        np.array([cg * cc, cg * sc, -sg]),
        np.array([-sc, cc, 0.0]),
        np.array([sg * cc, sg * sc, cg]),
    )


def test_default_gate_is_the_chi_square_quantile() -> None:
    assert chi2.ppf(0.999, 3) == pytest.approx(NIS_GATE_3DOF_999, rel=1e-12)
    assert EstimatorParams().nis_gate == NIS_GATE_3DOF_999


@pytest.mark.parametrize(
    ("target", "chi", "gamma", "expected"),
    [
        ((10.0, 0.0, 0.0), 0.0, 0.0, (10.0, 0.0, 0.0)),  # straight ahead
        ((0.0, 5.0, 0.0), 0.0, 0.0, (5.0, math.pi / 2, 0.0)),  # right wing
        ((0.0, -5.0, 0.0), 0.0, 0.0, (5.0, -math.pi / 2, 0.0)),  # left wing
        ((3.0, 0.0, -3.0), 0.0, 0.0, (3 * math.sqrt(2), 0.0, math.pi / 4)),  # ahead, above
        ((0.0, 0.0, 2.0), 0.0, 0.0, (2.0, 0.0, -math.pi / 2)),  # straight below
        ((-4.0, 0.0, 0.0), 0.0, 0.0, (4.0, math.pi, 0.0)),  # behind
        ((0.0, 10.0, 0.0), math.pi / 2, 0.0, (10.0, 0.0, 0.0)),  # flying east, target east
        ((10.0, 0.0, 0.0), math.pi / 2, 0.0, (10.0, -math.pi / 2, 0.0)),  # north is left
        ((10.0, 0.0, 0.0), 0.0, 0.3, (10.0, 0.0, -0.3)),  # climbing: level is below the nose
        ((0.0, 0.0, -7.0), 0.0, 0.3, (7.0, 0.0, math.pi / 2 - 0.3)),  # zenith, pitched
        ((-10.0, 0.0, 0.0), 0.0, 0.3, (10.0, math.pi, 0.3)),  # behind while climbing: above
    ],
)
def test_measurement_by_hand(target: Vec3, chi: float, gamma: float, expected: Vec3) -> None:
    r, az, el = measurement(target, ORIGIN, chi, gamma)
    assert r == pytest.approx(expected[0])
    assert wrap_pi(az - expected[1]) == pytest.approx(0.0, abs=1e-12)
    assert el == pytest.approx(expected[2], abs=1e-12)


def test_measurement_in_a_yawed_and_pitched_frame() -> None:
    chi, gamma = math.pi / 4, 0.2
    x_v, y_v, z_v = velocity_axes(chi, gamma)
    observer = (3.0, -1.0, -50.0)
    # 5 m along the velocity, 2 m to the right wing, 1 m "up" in the body frame.
    target = tuple(np.array(observer) + 5 * x_v + 2 * y_v - 1 * z_v)
    r, az, el = measurement(target, observer, chi, gamma)
    assert (r, az, el) == pytest.approx(
        (math.sqrt(30), math.atan2(2, 5), math.atan2(1, math.hypot(5, 2)))
    )


def relative_target(observer: Vec3, rel: Vec3) -> Vec3:
    return (observer[0] + rel[0], observer[1] + rel[1], observer[2] + rel[2])


@given(coordinate, coordinate, coordinate, coordinate, coordinate, angle, pitch)
def test_jacobian_matches_finite_differences(
    ox: float, oy: float, rx: float, ry: float, rz: float, chi: float, gamma: float
) -> None:
    observer = (ox, oy, -20.0)
    target = relative_target(observer, (rx, ry, rz))
    x_v, y_v, _ = velocity_axes(chi, gamma)
    rel = np.array([rx, ry, rz])
    # Away from the singular geometry: too close, or (nearly) on the body z axis.
    assume(np.linalg.norm(rel) > 0.5)
    assume(math.hypot(rel @ x_v, rel @ y_v) > 0.2 * np.linalg.norm(rel))
    jac = np.array(measurement_jacobian(target, observer, chi, gamma))
    h = 1e-6
    for i in range(3):
        ahead, behind = list(target), list(target)
        ahead[i] += h
        behind[i] -= h
        za = measurement(tuple(ahead), observer, chi, gamma)  # type: ignore[arg-type]
        zb = measurement(tuple(behind), observer, chi, gamma)  # type: ignore[arg-type]
        fd = [
            (za[0] - zb[0]) / (2 * h),
            wrap_pi(za[1] - zb[1]) / (2 * h),
            (za[2] - zb[2]) / (2 * h),
        ]
        assert jac[:, i] == pytest.approx(fd, rel=1e-5, abs=1e-6)


@given(st.floats(0.5, 100.0), angle, st.floats(-1.5, 1.5), coordinate, coordinate, angle, pitch)
def test_inverse_measurement_round_trip_and_jacobian(
    r: float, az: float, el: float, ox: float, oy: float, chi: float, gamma: float
) -> None:
    observer = (ox, oy, -10.0)
    pos, jac = inverse_measurement(r, az, el, observer, chi, gamma)
    back = measurement(pos, observer, chi, gamma)
    assert back[0] == pytest.approx(r, rel=1e-9)
    assert wrap_pi(back[1] - az) == pytest.approx(0.0, abs=1e-7)
    assert back[2] == pytest.approx(el, abs=1e-9)
    forward = np.array(measurement_jacobian(pos, observer, chi, gamma))
    assert forward @ np.array(jac) == pytest.approx(np.eye(3), abs=1e-6)


def test_constant_velocity_model_closed_form() -> None:
    model = ConstantVelocityModel(accel_noise_std_m_s2=2.0)
    dt = 0.1
    f, q = model.F(dt), model.Q(dt)
    assert f @ np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]) == pytest.approx(
        [1.4, 2.5, 3.6, 4.0, 5.0, 6.0]
    )
    # A constant acceleration w over dt moves the state by G w, G = [dt^2/2; dt].
    assert q[0, 0] == pytest.approx(4.0 * dt**4 / 4)
    assert q[1, 4] == pytest.approx(4.0 * dt**3 / 2)
    assert q[5, 5] == pytest.approx(4.0 * dt**2)
    assert q[0, 1] == 0.0
    g = np.vstack([dt**2 / 2 * np.eye(3), dt * np.eye(3)])
    assert q == pytest.approx(4.0 * g @ g.T)
    a, b = 0.004, 0.006
    assert model.F(a) @ model.F(b) == pytest.approx(model.F(a + b))


def camera(t: float, target: Vec3, observer: Vec3, chi: float, gamma: float) -> CameraMeasurement:
    r, az, el = measurement(target, observer, chi, gamma)
    return CameraMeasurement(t, r, az, el, RANGE_STD, ANGLE_STD)


def noisy_camera(
    rng: np.random.Generator, t: float, target: Vec3, observer: Vec3, chi: float, gamma: float
) -> CameraMeasurement:
    r, az, el = measurement(target, observer, chi, gamma)
    n = rng.standard_normal(3)
    return CameraMeasurement(
        t,
        r + RANGE_STD * n[0],
        wrap_pi(az + ANGLE_STD * n[1]),
        el + ANGLE_STD * n[2],
        RANGE_STD,
        ANGLE_STD,
    )


def tracked(n_frames: int = 100) -> tuple[NeighbourEstimator, Vec3]:
    """A filter that has followed a still target 8 m ahead for a while (noise-free)."""
    est = NeighbourEstimator(ConstantVelocityModel(SIGMA_A))
    target = (8.0, 1.0, -1.0)
    for k in range(n_frames):
        est.update(camera(k * FRAME_S, target, ORIGIN, 0.0, 0.0), ORIGIN, 0.0, 0.0)
    return est, target


def test_first_detection_initialises_from_the_inverse_measurement() -> None:
    est = NeighbourEstimator(
        ConstantVelocityModel(SIGMA_A), EstimatorParams(initial_velocity_std_m_s=7.0)
    )
    assert not est.initialised
    assert est.predicted(1.0) is None
    assert est.estimate() is None
    chi, gamma, observer = 0.5, 0.1, (1.0, 2.0, -30.0)
    m = CameraMeasurement(2.5, 12.0, 0.3, -0.1, 0.2, 0.01)
    assert est.update(m, observer, chi, gamma) is UpdateOutcome.INITIALISED
    pos, jac = inverse_measurement(12.0, 0.3, -0.1, observer, chi, gamma)
    e = est.estimate()
    assert e is not None
    assert e.time_s == 2.5
    assert e.pos_ned_m == pytest.approx(pos)
    assert e.vel_ned_m_s == (0.0, 0.0, 0.0)
    j = np.array(jac)
    expected_pos_cov = j @ np.diag([0.04, 1e-4, 1e-4]) @ j.T
    assert e.covariance[:3, :3] == pytest.approx(expected_pos_cov)
    assert e.covariance[3:, 3:] == pytest.approx(49.0 * np.eye(3))
    assert e.covariance[:3, 3:] == pytest.approx(np.zeros((3, 3)))
    assert e.pos_cov_trace_m2 == pytest.approx(np.trace(expected_pos_cov))
    assert e.vel_cov_trace_m2_s2 == pytest.approx(147.0)
    assert math.isnan(est.last_nis)


def test_predicted_extrapolates_without_touching_the_filter() -> None:
    est = NeighbourEstimator(ConstantVelocityModel(SIGMA_A))
    for k in range(30):  # target moving north at 2 m/s
        est.update(
            camera(k * FRAME_S, (8.0 + 2.0 * k * FRAME_S, 0.0, 0.0), ORIGIN, 0.0, 0.0),
            ORIGIN,
            0.0,
            0.0,
        )
    now = est.estimate()
    assert now is not None
    ahead = est.predicted(now.time_s + 0.25)
    assert ahead is not None
    f, q = est.model.F(0.25), est.model.Q(0.25)
    assert ahead.state == pytest.approx(tuple(f @ np.array(now.state)))
    assert ahead.covariance == pytest.approx(f @ now.covariance @ f.T + q)
    assert ahead.pos_ned_m[0] == pytest.approx(now.pos_ned_m[0] + 0.25 * now.vel_ned_m_s[0])
    after = est.estimate()
    assert after is not None
    assert after.state == now.state
    assert np.array_equal(after.covariance, now.covariance)
    assert est.time_s == now.time_s
    same = est.predicted(now.time_s)
    assert same is not None
    assert same.state == now.state
    with pytest.raises(ValueError, match="back"):
        est.predicted(now.time_s - 0.1)


def test_out_of_sequence_measurement_is_dropped_and_counted() -> None:
    est, target = tracked(50)
    before = est.estimate()
    assert before is not None
    late = camera(before.time_s - 0.005, target, ORIGIN, 0.0, 0.0)
    assert est.update(late, ORIGIN, 0.0, 0.0) is UpdateOutcome.OUT_OF_SEQUENCE
    after = est.estimate()
    assert after is not None
    assert (after.time_s, after.state) == (before.time_s, before.state)
    assert est.counters.out_of_sequence == 1
    same_time = camera(before.time_s, target, ORIGIN, 0.0, 0.0)
    assert est.update(same_time, ORIGIN, 0.0, 0.0) is UpdateOutcome.ACCEPTED


@pytest.mark.parametrize(
    "bad",
    [
        CameraMeasurement(1.0, math.nan, 0.0, 0.0, RANGE_STD, ANGLE_STD),
        CameraMeasurement(1.0, 5.0, math.inf, 0.0, RANGE_STD, ANGLE_STD),
        CameraMeasurement(1.0, -5.0, 0.0, 0.0, RANGE_STD, ANGLE_STD),
        CameraMeasurement(1.0, 5.0, 0.0, 0.0, 0.0, ANGLE_STD),
        CameraMeasurement(math.nan, 5.0, 0.0, 0.0, RANGE_STD, ANGLE_STD),
    ],
)
def test_malformed_measurement_is_dropped_and_counted(bad: CameraMeasurement) -> None:
    est = NeighbourEstimator(ConstantVelocityModel(SIGMA_A))
    assert est.update(bad, ORIGIN, 0.0, 0.0) is UpdateOutcome.INVALID
    assert not est.initialised
    assert est.counters.invalid == 1


def test_gate_rejects_a_gross_outlier_and_keeps_the_prediction() -> None:
    est, target = tracked()
    t = est.time_s
    assert t is not None
    t_next = t + FRAME_S
    expected = est.predicted(t_next)
    assert expected is not None
    outlier = dataclasses.replace(camera(t_next, target, ORIGIN, 0.0, 0.0), range_m=10.0)
    assert est.update(outlier, ORIGIN, 0.0, 0.0) is UpdateOutcome.REJECTED
    assert est.last_nis > NIS_GATE_3DOF_999
    after = est.estimate()
    assert after is not None
    assert after.time_s == t_next
    assert after.state == pytest.approx(expected.state, abs=1e-12)
    assert after.covariance == pytest.approx(expected.covariance, abs=1e-15)
    c = est.counters
    assert (c.rejected, c.consecutive_rejections) == (1, 1)
    good = camera(t_next + FRAME_S, target, ORIGIN, 0.0, 0.0)
    assert est.update(good, ORIGIN, 0.0, 0.0) is UpdateOutcome.ACCEPTED
    assert est.last_nis < 1.0
    assert est.counters.consecutive_rejections == 0


def test_consecutive_rejections_restart_the_track() -> None:
    est = NeighbourEstimator(
        ConstantVelocityModel(SIGMA_A), EstimatorParams(max_consecutive_rejections=3)
    )
    target = (8.0, 1.0, -1.0)
    for k in range(100):
        est.update(camera(k * FRAME_S, target, ORIGIN, 0.0, 0.0), ORIGIN, 0.0, 0.0)
    # The neighbour is suddenly somewhere else (say, a different aircraft).
    moved = (20.0, -5.0, 3.0)
    outcomes = [
        est.update(camera((100 + k) * FRAME_S, moved, ORIGIN, 0.0, 0.0), ORIGIN, 0.0, 0.0)
        for k in range(5)
    ]
    assert outcomes[:3] == [UpdateOutcome.REJECTED] * 3
    assert outcomes[3] is UpdateOutcome.INITIALISED
    assert outcomes[4] is UpdateOutcome.ACCEPTED
    e = est.estimate()
    assert e is not None
    assert e.pos_ned_m == pytest.approx(moved, abs=1e-6)
    c = est.counters
    assert (c.rejected, c.reinitialisations, c.consecutive_rejections) == (3, 1, 0)


def test_azimuth_residual_is_wrapped_behind_the_observer() -> None:
    est = NeighbourEstimator(ConstantVelocityModel(SIGMA_A))
    # Straight behind, drifting from the left of the tail to its right: the
    # azimuth jumps from about -pi to about +pi, a tiny change.
    for k in range(60):
        target = (-10.0, -0.02 + 0.04 * k / 59, 0.0)
        outcome = est.update(camera(k * FRAME_S, target, ORIGIN, 0.0, 0.0), ORIGIN, 0.0, 0.0)
        assert outcome is not UpdateOutcome.REJECTED
        if k:
            assert est.last_nis < 1.0
    e = est.estimate()
    assert e is not None
    assert e.pos_ned_m == pytest.approx((-10.0, 0.02, 0.0), abs=1e-3)


def test_predicts_through_missing_frames() -> None:
    est = NeighbourEstimator(ConstantVelocityModel(SIGMA_A))

    def target(t: float) -> Vec3:
        return (8.0 + 3.0 * t, 1.0 - 1.0 * t, -1.0)

    for k in range(100):
        t = k * FRAME_S
        est.update(camera(t, target(t), ORIGIN, 0.0, 0.0), ORIGIN, 0.0, 0.0)
    t_gap = 1.0 + 0.5  # half a second of frames lost
    assert (
        est.update(camera(t_gap, target(t_gap), ORIGIN, 0.0, 0.0), ORIGIN, 0.0, 0.0)
        is UpdateOutcome.ACCEPTED
    )
    assert est.last_nis < 1.0
    e = est.estimate()
    assert e is not None
    assert e.pos_ned_m == pytest.approx(target(t_gap), abs=1e-3)
    assert e.vel_ned_m_s == pytest.approx((3.0, -1.0, 0.0), abs=1e-2)


@dataclass(frozen=True, slots=True)
class InterleavedConstantVelocity:
    """The constant-velocity model with its states ordered (x, vx, y, vy, z, vz)."""

    inner: ConstantVelocityModel
    order: tuple[int, ...] = (0, 3, 1, 4, 2, 5)

    @property
    def dim(self) -> int:
        return 6

    @property
    def position_indices(self) -> tuple[int, int, int]:
        return (0, 2, 4)

    @property
    def velocity_indices(self) -> tuple[int, int, int]:
        return (1, 3, 5)

    @property
    def acceleration_indices(self) -> None:
        return None

    def _permute(self, m: FloatArray) -> FloatArray:
        return m[np.ix_(self.order, self.order)]

    def F(self, dt_s: float) -> FloatArray:
        return self._permute(self.inner.F(dt_s))

    def Q(self, dt_s: float) -> FloatArray:
        return self._permute(self.inner.Q(dt_s))

    def initial_covariance(
        self, position_cov_m2: FloatArray, velocity_std_m_s: float
    ) -> FloatArray:
        return self._permute(self.inner.initial_covariance(position_cov_m2, velocity_std_m_s))


def test_the_state_layout_is_the_models_to_decide() -> None:
    standard = NeighbourEstimator(ConstantVelocityModel(SIGMA_A))
    interleaved = NeighbourEstimator(InterleavedConstantVelocity(ConstantVelocityModel(SIGMA_A)))
    rng = np.random.default_rng(7)
    for k in range(40):
        t = k * FRAME_S
        m = noisy_camera(rng, t, (8.0 + t, 2.0, -1.0), ORIGIN, 0.1, 0.0)
        assert standard.update(m, ORIGIN, 0.1, 0.0) is interleaved.update(m, ORIGIN, 0.1, 0.0)
    a, b = standard.predicted(0.45), interleaved.predicted(0.45)
    assert a is not None
    assert b is not None
    assert b.pos_ned_m == pytest.approx(a.pos_ned_m, abs=1e-9)
    assert b.vel_ned_m_s == pytest.approx(a.vel_ned_m_s, abs=1e-9)
    assert b.pos_cov_trace_m2 == pytest.approx(a.pos_cov_trace_m2, rel=1e-9)
    assert standard.last_nis == pytest.approx(interleaved.last_nis, rel=1e-9)


# --- Monte-Carlo consistency ------------------------------------------------

RUNS = 40
FRAMES = 150
WARM_UP = 50


@dataclass(frozen=True, slots=True)
class Trial:
    nees_at_image: FloatArray  # (RUNS, FRAMES)
    nees_at_arrival: FloatArray
    nis: FloatArray


def nees(estimate_state: tuple[float, ...], covariance: FloatArray, truth: FloatArray) -> float:
    err = np.array(estimate_state) - truth
    return float(err @ np.linalg.solve(covariance, err))


def observer_at(t: float) -> tuple[Vec3, float, float]:
    """A gently climbing observer on a straight line (course 0.3 rad, climb 0.05 rad)."""
    chi, gamma, speed = 0.3, 0.05, 10.0
    x_v = velocity_axes(chi, gamma)[0]
    p = np.array([0.0, 0.0, -50.0]) + speed * t * x_v
    return (float(p[0]), float(p[1]), float(p[2])), chi, gamma


def monte_carlo(seed: int, stamp_with_arrival_time: bool) -> Trial:
    """The target flies the model exactly: from one image to the next, a constant
    acceleration drawn with standard deviation SIGMA_A per axis."""
    rng = np.random.default_rng(seed)
    model = ConstantVelocityModel(SIGMA_A)
    shape = (RUNS, FRAMES)
    out = Trial(np.full(shape, np.nan), np.full(shape, np.nan), np.full(shape, np.nan))

    def fly(state: np.ndarray, dt: float, accel: np.ndarray) -> np.ndarray:
        return model.F(dt) @ state + np.concatenate([dt**2 / 2 * accel, dt * accel])

    for run in range(RUNS):
        est = NeighbourEstimator(model, EstimatorParams(initial_velocity_std_m_s=15.0))
        start, _, _ = observer_at(0.0)
        truth = np.array([start[0] + 8.0, start[1] + 3.0, start[2] - 1.0, 9.0, 3.5, -0.5])
        t = 0.0  # image time of the frame being processed
        accel = SIGMA_A * rng.standard_normal(3)
        for k in range(FRAMES):
            if k:
                dt = FRAME_S - LATENCY_S  # from the last arrival to this image
                truth = fly(truth, dt, accel)
                t += dt
                accel = SIGMA_A * rng.standard_normal(3)  # until the next image
            observer, chi, gamma = observer_at(t)
            target = (float(truth[0]), float(truth[1]), float(truth[2]))
            m = noisy_camera(rng, t, target, observer, chi, gamma)
            truth_at_image = truth
            # The frame arrives LATENCY_S later; the target moves on meanwhile.
            truth = fly(truth, LATENCY_S, accel)
            t += LATENCY_S
            if stamp_with_arrival_time:
                m = dataclasses.replace(m, image_time_s=t)
            outcome = est.update(m, observer, chi, gamma)
            if k == 0:
                assert outcome is UpdateOutcome.INITIALISED
                continue
            out.nis[run, k] = est.last_nis
            if not stamp_with_arrival_time:
                at_image = est.estimate()
                assert at_image is not None
                out.nees_at_image[run, k] = nees(
                    at_image.state, at_image.covariance, truth_at_image
                )
            now = est.predicted(t)
            assert now is not None
            out.nees_at_arrival[run, k] = nees(now.state, now.covariance, truth)
    return out


def chi2_band(dof: int, runs: int, confidence: float) -> tuple[float, float]:
    """Two-sided band of the mean of ``runs`` chi-square(dof) variables."""
    tail = (1 - confidence) / 2
    return (
        float(chi2.ppf(tail, dof * runs) / runs),
        float(chi2.ppf(1 - tail, dof * runs) / runs),
    )


@pytest.fixture(scope="module")
def with_image_time() -> Trial:
    return monte_carlo(seed=2023, stamp_with_arrival_time=False)


def test_nees_is_consistent(with_image_time: Trial) -> None:
    low, high = chi2_band(6, RUNS, 0.95)
    for series in (with_image_time.nees_at_image, with_image_time.nees_at_arrival):
        # Mean over runs of each run's time average: its spread is no wider
        # than that of a single chi-square sample's mean, so the band holds.
        assert low < series[:, WARM_UP:].mean() < high
        # And at the last frame, where the runs are independent samples.
        low99, high99 = chi2_band(6, RUNS, 0.99)
        assert low99 < series[:, -1].mean() < high99


def test_nis_is_consistent(with_image_time: Trial) -> None:
    nis = with_image_time.nis[:, WARM_UP:]
    # Innovations of a consistent filter are white: every NIS is an
    # independent chi-square(3) sample, so the band is that of all of them.
    low, high = chi2_band(3, nis.size, 0.99)
    assert low < nis.mean() < high
    assert high - low < 0.25  # tight enough to notice R off by 5 %
    # Honest measurements rarely reach the 99.9 % gate.
    assert np.mean(with_image_time.nis[:, 1:] > NIS_GATE_3DOF_999) < 0.005


def test_stamping_with_arrival_time_biases_the_estimate(with_image_time: Trial) -> None:
    late = monte_carlo(seed=2023, stamp_with_arrival_time=True)
    _, high = chi2_band(6, RUNS, 0.99)
    honest = with_image_time.nees_at_arrival[:, WARM_UP:].mean()
    biased = late.nees_at_arrival[:, WARM_UP:].mean()
    assert honest < high
    # 4 ms at ~10 m/s is a 4 cm lag, against position sigmas of a few cm:
    # the innovations cannot tell (the shifted track fits the model as well)
    # but the estimate is off.
    assert late.nis[:, WARM_UP:].mean() == pytest.approx(3.0, rel=0.05)
    assert biased > 1.5 * high


@pytest.mark.parametrize("seed", range(10))
def test_the_cheaper_update_is_filterpys_update(seed: int) -> None:
    from filterpy.kalman import ExtendedKalmanFilter

    from companion.estimator import _ExtendedKalmanFilter

    rng = np.random.default_rng(seed)
    ours, theirs = _ExtendedKalmanFilter(dim_x=6, dim_z=3), ExtendedKalmanFilter(dim_x=6, dim_z=3)
    a = rng.normal(size=(6, 6))
    x, p = rng.normal(size=(6, 1)), a @ a.T + np.eye(6)
    h, hx = rng.normal(size=(3, 6)), rng.normal(size=(3, 1))
    r, z = np.diag(rng.uniform(0.01, 1, 3)), rng.normal(size=(3, 1))
    for f in (ours, theirs):
        f.x, f.P, f.R = x.copy(), p.copy(), r.copy()
        f.update(z, lambda _x: h, lambda _x: hx)
    for name in ("x", "P", "S", "SI", "K", "y", "z", "x_post", "P_post"):
        assert np.allclose(getattr(ours, name), getattr(theirs, name), rtol=1e-10, atol=1e-12), name


@pytest.mark.parametrize("seed", range(10))
def test_predict_and_q_are_filterpys_bit_for_bit(seed: int) -> None:
    from filterpy.common import Q_discrete_white_noise
    from filterpy.kalman import ExtendedKalmanFilter

    from companion.estimator import ConstantVelocityModel, _ExtendedKalmanFilter

    rng = np.random.default_rng(seed)
    dt, sigma = float(rng.uniform(1e-3, 0.5)), float(rng.uniform(0.1, 5.0))
    model = ConstantVelocityModel(accel_noise_std_m_s2=sigma)
    theirs_q = Q_discrete_white_noise(dim=2, dt=dt, var=sigma**2, block_size=3, order_by_dim=False)
    assert np.array_equal(model.Q(dt), theirs_q)
    ours, theirs = _ExtendedKalmanFilter(dim_x=6, dim_z=3), ExtendedKalmanFilter(dim_x=6, dim_z=3)
    a = rng.normal(size=(6, 6))
    x, p = rng.normal(size=(6, 1)), a @ a.T + np.eye(6)
    for f in (ours, theirs):
        f.x, f.P, f.F, f.Q = x.copy(), p.copy(), model.F(dt), model.Q(dt)
        f.predict()
    for name in ("x", "P", "x_prior", "P_prior"):
        assert np.array_equal(getattr(ours, name), getattr(theirs, name)), name
