"""Issue 12: the constant-acceleration process model, the acceleration feed-forward and
the -ca scenarios (in memory): closed forms, lag, the switch, the configuration."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.linalg import expm

from companion.config import EstimatorConfig
from companion.controller import (
    Feedforward,
    FormationController,
    inner_references,
    outer_loop_u,
    outer_loop_u_dot,
    reference_rates,
)
from companion.core import controller_gains
from companion.estimator import (
    CameraMeasurement,
    ConstantVelocityModel,
    NeighbourEstimator,
    measurement,
)
from companion.process_models import ConstantAccelerationModel, process_model
from formation.config_loading import ConfigError
from formation.inmemory import InMemoryFormation
from formation.metrics import compute_metrics
from formation.run_records import statuses_from_tlog, truth_from_rows
from formation.scenario import companion_config, load_scenario
from tests.support.scenarios import scenario_dict
from tests.test_controller import QUIET

Vec3 = tuple[float, float, float]
CONFIGS = Path(__file__).resolve().parents[1] / "configs"


# --- the process model --------------------------------------------------------


def chain_of_integrators() -> tuple[np.ndarray, np.ndarray]:
    """A (9 x 9) and B (9 x 3) of p' = v, v' = a, a' = jerk."""
    a = np.zeros((9, 9))
    a[0:3, 3:6] = np.eye(3)
    a[3:6, 6:9] = np.eye(3)
    b = np.zeros((9, 3))
    b[6:9, :] = np.eye(3)
    return a, b


@pytest.mark.parametrize("dt", [0.004, 0.01, 0.1, 0.7])
def test_constant_acceleration_f_and_q_are_the_closed_forms(dt: float) -> None:
    model = ConstantAccelerationModel(jerk_noise_std_m_s3=3.0, initial_accel_std_m_s2=1.0)
    a, b = chain_of_integrators()
    assert model.F(dt) == pytest.approx(expm(a * dt), abs=1e-12)
    # A jerk j held over dt moves the state by G j, G = integral of expm(A s) B ds: the
    # upper right block of expm([[A, B], [0, 0]] dt) (Van Loan).
    augmented = np.zeros((12, 12))
    augmented[:9, :9], augmented[:9, 9:] = a, b
    g = expm(augmented * dt)[:9, 9:]
    assert model.Q(dt) == pytest.approx(9.0 * g @ g.T, rel=1e-9, abs=1e-18)
    assert model.Q(dt)[0, 0] == pytest.approx(9.0 * dt**6 / 36)
    assert model.Q(dt)[8, 8] == pytest.approx(9.0 * dt**2)
    assert model.Q(dt)[0, 1] == 0.0  # axes independent
    assert model.F(0.3) @ model.F(dt) == pytest.approx(model.F(0.3 + dt))


def test_a_new_track_has_the_models_acceleration_spread() -> None:
    model = ConstantAccelerationModel(jerk_noise_std_m_s3=3.0, initial_accel_std_m_s2=1.5)
    p = model.initial_covariance(np.eye(3) * 0.01, 2.0)
    assert np.diag(p) == pytest.approx([0.01] * 3 + [4.0] * 3 + [2.25] * 3)
    with pytest.raises(ValueError, match="jerk_noise_std_m_s3"):
        ConstantAccelerationModel(jerk_noise_std_m_s3=0.0, initial_accel_std_m_s2=1.0)


def test_the_configuration_names_the_model() -> None:
    ca = process_model(EstimatorConfig(process_model="constant_acceleration", jerk_sigma_m_s3=7.0))
    assert ca == ConstantAccelerationModel(7.0, 2.0)
    assert process_model(EstimatorConfig(accel_sigma_m_s2=3.0)) == ConstantVelocityModel(3.0)


ACCEL: Vec3 = (0.4, 1.2, -0.6)


def accelerating(t: float) -> Vec3:
    """A target 6 m ahead moving at (1.5, 0, 0) m/s and accelerating at ACCEL."""
    v0 = (1.5, 0.0, 0.0)
    p0 = (6.0, 1.0, -1.0)
    return (
        p0[0] + v0[0] * t + 0.5 * ACCEL[0] * t * t,
        p0[1] + v0[1] * t + 0.5 * ACCEL[1] * t * t,
        p0[2] + v0[2] * t + 0.5 * ACCEL[2] * t * t,
    )


def track(estimator: NeighbourEstimator, duration_s: float) -> None:
    """Noise-free frames at 100 Hz of the accelerating target, seen from a still observer."""
    origin = (0.0, 0.0, 0.0)
    for k in range(round(duration_s / 0.01) + 1):
        t = k * 0.01
        r, az, el = measurement(accelerating(t), origin, 0.0, 0.0)
        estimator.update(CameraMeasurement(t, r, az, el, 0.05, 0.005), origin, 0.0, 0.0)


def test_a_constant_acceleration_is_tracked_without_the_constant_velocity_lag() -> None:
    t_end = 6.0
    truth_pos = accelerating(t_end)
    truth_vel = (1.5 + ACCEL[0] * t_end, ACCEL[1] * t_end, ACCEL[2] * t_end)
    ca = NeighbourEstimator(ConstantAccelerationModel(4.0, 2.0))
    cv = NeighbourEstimator(ConstantVelocityModel(2.0))
    track(ca, t_end)
    track(cv, t_end)
    e_ca, e_cv = ca.estimate(), cv.estimate()
    assert e_ca is not None and e_cv is not None
    assert e_cv.accel_ned_m_s2 is None
    assert e_ca.accel_ned_m_s2 == pytest.approx(ACCEL, abs=0.01)
    ca_vel_error = math.dist(e_ca.vel_ned_m_s, truth_vel)
    cv_vel_error = math.dist(e_cv.vel_ned_m_s, truth_vel)
    assert ca_vel_error < 0.002
    assert cv_vel_error > 0.02  # the constant-velocity model lags
    assert math.dist(e_ca.pos_ned_m, truth_pos) < 1e-3
    # A prediction half a second ahead: the constant-velocity one falls behind by a t^2 / 2.
    ahead_ca, ahead_cv = ca.predicted(t_end + 0.5), cv.predicted(t_end + 0.5)
    assert ahead_ca is not None and ahead_cv is not None
    assert math.dist(ahead_ca.pos_ned_m, accelerating(t_end + 0.5)) < 0.005
    assert math.dist(ahead_cv.pos_ned_m, accelerating(t_end + 0.5)) > 0.1


# --- the feed-forward ---------------------------------------------------------

GAINS = QUIET  # the paper cases' gains, differentiators started on their first input
FEEDFORWARD = dataclasses.replace(GAINS, feedforward=Feedforward.ACCELERATION)


def scene(t: float) -> tuple[Vec3, Vec3, Vec3, Vec3, Vec3]:
    """Own position and velocity (a straight line), the reference's position, velocity and
    acceleration (a constant acceleration) at t."""
    own_vel = (1.2, 0.3, -0.2)
    own = (0.5 + own_vel[0] * t, -1.0 + own_vel[1] * t, 0.2 + own_vel[2] * t)
    a = (0.3, 0.8, -0.4)
    ref_vel = (1.0 + a[0] * t, 0.5 + a[1] * t, 0.1 + a[2] * t)
    ref = (
        1.0 + t + 0.5 * a[0] * t * t,
        0.5 * t + 0.5 * a[1] * t * t,
        0.1 * t + 0.5 * a[2] * t * t,
    )
    return own, own_vel, ref, ref_vel, a


def references_at(t: float) -> tuple[float, float, float]:
    own, _, ref, ref_vel, _ = scene(t)
    _, u = outer_loop_u(own, ref, ref_vel, (-2.0, 2.0, 0.0), GAINS.a_m_s, GAINS.rho_per_m)
    return inner_references(u, 0.0, 0.0)


def test_the_feedforward_is_the_chain_rule_of_the_inner_references() -> None:
    t, h = 0.7, 1e-5
    own, own_vel, ref, ref_vel, a = scene(t)
    error, u = outer_loop_u(own, ref, ref_vel, (-2.0, 2.0, 0.0), GAINS.a_m_s, GAINS.rho_per_m)
    u_dot = outer_loop_u_dot(error, own_vel, ref_vel, a, GAINS.a_m_s, GAINS.rho_per_m)
    later, earlier = references_at(t + h), references_at(t - h)
    numeric = [(p - m) / (2 * h) for p, m in zip(later, earlier, strict=True)]
    assert reference_rates(u, u_dot) == pytest.approx(numeric, rel=1e-6, abs=1e-8)
    # What the controller reports as the references' derivatives is that chain rule.
    speed = math.sqrt(sum(c * c for c in own_vel))
    chi, gamma = math.atan2(own_vel[1], own_vel[0]), -math.asin(own_vel[2] / speed)
    out = FormationController(FEEDFORWARD).step(
        own, speed, chi, gamma, ref, ref_vel, (-2.0, 2.0, 0.0), 1, a
    )
    rates = (out.v_d_dot_m_s2, out.chi_d_dot_rad_s, out.gamma_d_dot_rad_s)
    assert rates == pytest.approx(numeric, rel=1e-6, abs=1e-8)


def test_the_switch_chooses_the_differentiators_or_the_feedforward() -> None:
    own, own_vel, ref, ref_vel, a = scene(0.0)
    speed = math.sqrt(sum(c * c for c in own_vel))
    chi, gamma = math.atan2(own_vel[1], own_vel[0]), -math.asin(own_vel[2] / speed)
    args = (own, speed, chi, gamma, ref, ref_vel, (-2.0, 2.0, 0.0), 1)
    # Off (the default): the acceleration is not read; the differentiators start at
    # their first input and report 0 on the first step.
    plain = FormationController(GAINS).step(*args)
    assert FormationController(GAINS).step(*args, a) == plain
    assert (plain.v_d_dot_m_s2, plain.chi_d_dot_rad_s, plain.gamma_d_dot_rad_s) == (0, 0, 0)
    on = FormationController(FEEDFORWARD).step(*args, a)
    assert on.chi_d_dot_rad_s != 0.0
    assert on.accel_unsaturated_m_s2 != plain.accel_unsaturated_m_s2
    with pytest.raises(ValueError, match="acceleration"):
        FormationController(FEEDFORWARD).step(*args)


def test_the_configuration_wires_the_switch_and_refuses_it_without_an_acceleration(
    tmp_path: Path,
) -> None:
    scenario = load_scenario(CONFIGS / "case3-ca.yaml")
    gains = controller_gains(companion_config(scenario, 2, lockstep=True))
    assert gains.feedforward is Feedforward.NONE
    assert gains.boundary_layer == (0.48, 0.48, 0.48)  # the boundary layer is flown
    assert gains.command_filter_lead == 0.893 and gains.command_filter_rate_limit == 0.847
    # The feed-forward replaces the differentiators the command filter filters: off.
    data = scenario_dict(
        "case3-ca", controller={"feedforward": "acceleration", "command_filter": None}
    )
    on = tmp_path / "on.yaml"
    on.write_text(yaml.safe_dump(data))
    gains = controller_gains(companion_config(load_scenario(on), 2, lockstep=True))
    assert gains.feedforward is Feedforward.ACCELERATION
    data["estimator"] = {"process_model": "constant_velocity"}
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as refused:
        load_scenario(bad)
    message = str(refused.value)
    assert "\n" not in message
    assert "controller.feedforward: acceleration needs estimator.process_model" in message
    data["estimator"] = {"process_model": "constant_jerk"}
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"estimator\.process_model"):
        load_scenario(bad)


# --- the -ca scenarios in memory ----------------------------------------------


def followers(name: str) -> dict[int, dict[str, float]]:
    scenario = load_scenario(CONFIGS / f"{name}.yaml")
    formation = InMemoryFormation.from_scenario(scenario)
    formation.run()
    truth = truth_from_rows(formation.plant.truth_rows)
    statuses = statuses_from_tlog(b"".join(formation.plant.tlog))
    metrics = compute_metrics(
        scenario, truth, statuses, formation.plant.counters_dict(), {}, mode="lockstep"
    )
    return {v["sysid"]: v for v in metrics["vehicles"] if v["role"] == "follower"}


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_cases_1_and_2_hold_as_closely_as_the_paper_ones_and_chatter_less(case: str) -> None:
    paper, improved = followers(case), followers(f"{case}-ca")
    assert paper.keys() == improved.keys()
    for sysid, v in improved.items():
        assert v["rms_error_last_10s_m"] <= paper[sysid]["rms_error_last_10s_m"], sysid
        assert v["input_chatter_m_s2"] < paper[sysid]["input_chatter_m_s2"], sysid
