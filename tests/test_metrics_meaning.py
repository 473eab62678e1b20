"""Figures that mean what they say: the strict settle band, a UAV that started inside
it, the input bounds in force after a PARAM_SET, the flight's and the command's wall
time."""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import pytest

from formation import metrics, run_records, summary
from formation.config_loading import load_mapping, validate
from formation.run_records import BoundValue, statuses_from_tlog
from formation.scenario import Scenario
from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID, COMPANION_COMPONENT_ID
from tests.support.scenarios import CONFIGS

DT = 0.01
THRESHOLD = 0.5  # case 1's settle threshold
OFFSET = (-2.0, 2.0, 0.0)
STAMP = struct.Struct(">Q")


def scenario(followers: int = 1) -> Scenario:
    """Case 1's leader and threshold, with followers 2, 3, ... of UAV 1 at ``OFFSET``."""
    start = {"pos_ned_m": (0.0, 0.0, 0.0)}
    followed = (
        {"sysid": 2 + k, "reference_sysid": 1, "offset_ned_m": OFFSET, "initial": start}
        for k in range(followers)
    )
    vehicles = ({"sysid": 1, "role": "leader", "initial": start}, *followed)
    data = load_mapping(CONFIGS / "case1.yaml")  # sequences as tuples, as the models want
    return validate(Scenario, {**data, "vehicles": vehicles}, "test")


def rows(sysid: int, positions: Any, accels: Any = None) -> list[tuple[Any, ...]]:
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3).tolist()
    acc = np.zeros((len(pos), 3)).tolist() if accels is None else accels
    return [
        (k * DT, sysid, *p, 1.0, 0.0, 0.0, *a, "OFFBOARD", 1)
        for k, (p, a) in enumerate(zip(pos, acc, strict=True))
    ]


def leader(steps: int) -> np.ndarray:
    """Positions on a binary grid, so that follower errors below come out exact."""
    return np.array([(0.25 * k, 0.5 * k, 0.0) for k in range(steps)])


def follower(lead: np.ndarray, miss_z_m: list[float]) -> np.ndarray:
    return lead + OFFSET + np.array([(0.0, 0.0, z) for z in miss_z_m])


def vehicles(result: dict[str, Any]) -> dict[int, dict[str, Any]]:
    return {v["sysid"]: v for v in result["vehicles"]}


def compute(sc: Scenario, truth: metrics.Truth, statuses: Any = None, **kw: Any) -> dict[str, Any]:
    statuses = {} if statuses is None else statuses
    return metrics.compute_metrics(sc, truth, statuses, {}, {}, "lockstep", **kw)


# -- the settle band ----------------------------------------------------------------


def test_an_error_exactly_at_the_threshold_is_outside_the_band() -> None:
    t_s = np.arange(4) * DT
    at = np.full(4, THRESHOLD)
    assert metrics.settling_time_s(t_s, at, THRESHOLD) is None
    assert not metrics.started_settled(at, THRESHOLD)
    edge_then_in = np.array([THRESHOLD, 0.49, 0.3, 0.2])
    assert metrics.settling_time_s(t_s, edge_then_in, THRESHOLD) == pytest.approx(DT)
    assert not metrics.started_settled(edge_then_in, THRESHOLD)
    inside = np.nextafter(at, 0.0)
    assert metrics.settling_time_s(t_s, inside, THRESHOLD) == 0.0
    assert metrics.started_settled(inside, THRESHOLD)
    left_and_came_back = np.array([0.1, 0.6, 0.2, 0.1])
    assert metrics.settling_time_s(t_s, left_and_came_back, THRESHOLD) == pytest.approx(2 * DT)
    assert not metrics.started_settled(left_and_came_back, THRESHOLD)
    assert not metrics.started_settled(np.zeros(0), THRESHOLD)


def test_a_uav_that_started_inside_the_band_is_flagged_and_one_at_its_edge_is_not() -> None:
    sc = scenario(followers=3)
    lead = leader(4)
    truth = run_records.truth_from_rows(
        rows(1, lead)
        + rows(2, follower(lead, [0.25, 0.25, 0.125, 0.0]))  # inside from the start
        + rows(3, follower(lead, [0.5, 0.25, 0.125, 0.0]))  # on the edge, then inside
        + rows(4, follower(lead, [0.5, 0.5, 0.5, 0.5]))  # on the edge throughout
    )
    result = vehicles(compute(sc, truth))
    assert result[2]["settling_time_s"] == 0.0
    assert result[2]["started_settled"] is True
    assert result[2]["initial_error_m"] == 0.25
    assert result[3]["settling_time_s"] == pytest.approx(DT)
    assert result[3]["started_settled"] is False
    assert result[3]["initial_error_m"] == 0.5
    assert result[4]["settling_time_s"] is None
    assert result[4]["settled"] is False
    assert result[4]["started_settled"] is False


def test_the_summary_says_which_uav_started_inside_the_band() -> None:
    sc = scenario(followers=2)
    lead = leader(4)
    truth = run_records.truth_from_rows(
        rows(1, lead)
        + rows(2, follower(lead, [0.25, 0.25, 0.125, 0.0]))
        + rows(3, follower(lead, [0.5, 0.25, 0.125, 0.0]))
    )
    lines = summary.format_summary(compute(sc, truth, wall_s=1.0)).splitlines()
    notes = [line for line in lines if "inside the band" in line]
    assert len(notes) == 1
    assert notes[0].startswith("UAV 2:")
    assert "0.250 m < 0.5 m" in notes[0]
    assert "strictly" in lines[5]


# -- input bounds in force ------------------------------------------------------------


def param_value(sysid: int, component: int, t_s: float, name: str, value: float) -> bytes:
    msg = mavlink.MAVLink_param_value_message(
        name.encode("ascii"), value, mavlink.MAV_PARAM_TYPE_REAL32, 17, 0
    )
    return STAMP.pack(round(t_s * 1e6)) + MavCodec(sysid, component).encode(msg)


def test_a_param_set_bound_counts_from_its_time_on() -> None:
    sc = scenario()
    lead = leader(4)
    accel = [(3.0, 0.0, 0.0)] * 4  # well inside the scenario's 5 m/s^2
    truth = run_records.truth_from_rows(
        rows(1, lead, accel) + rows(2, follower(lead, [0.0] * 4), accel)
    )
    tlog = b"".join(
        [
            param_value(2, AUTOPILOT_COMPONENT_ID, 0.02, "FORM_AX_MAX", 3.0),
            param_value(2, COMPANION_COMPONENT_ID, 0.0, "FORM_AX_MAX", 3.0),  # not an autopilot
            param_value(1, AUTOPILOT_COMPONENT_ID, 0.0, "FORM_AY_MAX", 5.0),  # a read: unchanged
            param_value(1, AUTOPILOT_COMPONENT_ID, 0.0, "FW_AIRSPD_TRIM", 3.0),  # not a bound
        ]
    )
    statuses = statuses_from_tlog(tlog)
    assert statuses.bounds == {
        2: (BoundValue(0.02, 0, 3.0),),
        1: (BoundValue(0.0, 1, 5.0),),
    }
    result = vehicles(compute(sc, truth, statuses))
    assert result[2]["saturated_fraction"] == pytest.approx(0.5)  # steps at 0.02 and 0.03
    assert result[2]["a_max_m_s2"] == [3.0, 5.0, 5.0]
    assert result[2]["a_max_changed"] is True
    assert result[1]["saturated_fraction"] == 0.0
    assert result[1]["a_max_changed"] is False
    assert vehicles(compute(sc, truth))[2]["saturated_fraction"] == 0.0  # no tlog: scenario's


def test_bounds_in_force_replace_one_axis_from_each_value_on() -> None:
    t_s = np.arange(5) * DT
    changes = (BoundValue(0.01, 2, 2.0), BoundValue(0.03, 2, 4.0), BoundValue(0.02, 0, 1.0))
    bounds = metrics.bounds_in_force(t_s, (5.0, 5.0, 5.0), changes)
    assert bounds.tolist() == [
        [5.0, 5.0, 5.0],
        [5.0, 5.0, 2.0],
        [1.0, 5.0, 2.0],
        [1.0, 5.0, 4.0],
        [1.0, 5.0, 4.0],
    ]


# -- wall time ----------------------------------------------------------------------


def test_the_flights_and_the_commands_wall_time_are_both_reported() -> None:
    sc = scenario()
    lead = leader(200)  # 2 s simulated
    truth = run_records.truth_from_rows(rows(1, lead) + rows(2, follower(lead, [0.0] * 200)))
    result = compute(sc, truth, wall_s=0.5, command_wall_s=8.0)
    assert result["wall_s"] == 0.5
    assert result["real_time_factor"] == pytest.approx(4.0)
    assert result["command_wall_s"] == 8.0
    assert result["command_real_time_factor"] == pytest.approx(0.25)
    header = summary.format_summary(result).splitlines()[0]
    assert "flight wall=0.50 s" in header
    assert "real-time factor=4.0" in header
    assert "command wall=8.00 s (0.2x real time)" in header
    untimed = compute(sc, truth, wall_s=0.5)
    assert untimed["command_wall_s"] is None
    assert untimed["command_real_time_factor"] is None
    assert "command wall" not in summary.format_summary(untimed)
    assert not math.isnan(untimed["real_time_factor"])
