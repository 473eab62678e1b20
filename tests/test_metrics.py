"""Run metrics: hand-built runs with known answers, then a real in-memory run of case 1."""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from formation import metrics, metrics_files, run_records, summary
from formation.config_loading import validate
from formation.inmemory import InMemoryFormation
from formation.scenario import Scenario
from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID, COMPANION_COMPONENT_ID
from sitl_plant.core import TRUTH_COLUMNS
from sitl_plant.records import COUNTERS_FILE, TLOG_FILE, TRUTH_FILE, format_truth_row
from tests.support.scenarios import scenario_dict
from tests.test_honest_figures import assert_inputs_as_commanded

DT = 0.01
STAMP = struct.Struct(">Q")


def p_d(t: float) -> tuple[float, float, float]:
    """Case 1's desired path, written out independently of ``companion.trajectory``."""
    return (t, math.sin(0.5 * t) + 0.5 * t + 0.5, t)


def vehicle(
    sysid: int,
    reference: int | None = None,
    offset: Sequence[float] = (0.0, 0.0, 0.0),
    **extra: Any,
) -> dict[str, Any]:
    entry: dict[str, Any] = {"sysid": sysid, "initial": {"pos_ned_m": [0.0, 0.0, 0.0]}}
    if reference is None:
        entry["role"] = "leader"
    else:
        entry.update(reference_sysid=reference, offset_ned_m=list(offset))
    entry.update(extra)
    return entry


def as_yaml_loads(value: Any) -> Any:
    """Sequences as tuples, the way ``load_scenario`` hands YAML to the strict models."""
    if isinstance(value, list | tuple):
        return tuple(as_yaml_loads(v) for v in value)
    if isinstance(value, dict):
        return {k: as_yaml_loads(v) for k, v in value.items()}
    return value


def make_scenario(vehicles: list[dict[str, Any]] | None = None, **changes: Any) -> Scenario:
    """Case 1 (its path, limits and threshold), with other vehicles if given."""
    if vehicles is not None:
        changes["vehicles"] = vehicles
    return validate(Scenario, as_yaml_loads(scenario_dict("case1", **changes)), "test")


def times(steps: int) -> np.ndarray:
    return np.arange(steps) * DT


def rows(
    sysid: int, positions: npt.ArrayLike, accels: npt.ArrayLike | None = None
) -> list[tuple[Any, ...]]:
    """Truth rows as the plant makes them: t = k * dt, a tuple of Python floats per step."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3).tolist()
    acc = np.zeros((len(pos), 3)) if accels is None else np.asarray(accels, dtype=np.float64)
    return [
        (k * DT, sysid, *p, 1.0, 0.0, 0.0, *a, "OFFBOARD", 1)
        for k, (p, a) in enumerate(zip(pos, acc.tolist(), strict=True))
    ]


def write_truth(path: Path, truth_rows: list[tuple[Any, ...]]) -> Path:
    path.write_text(",".join(TRUTH_COLUMNS) + "\n" + "".join(map(format_truth_row, truth_rows)))
    return path


def on_path(steps: int, shift: Sequence[float] = (0.0, 0.0, 0.0)) -> list[list[float]]:
    return [[c + s for c, s in zip(p_d(float(t)), shift, strict=True)] for t in times(steps)]


def status_frame(codec: MavCodec, t_s: float, solve_time_us: int = 0, state: int = 1) -> bytes:
    msg = mavlink.MAVLink_formation_status_message(
        round(t_s * 1e6),
        1,
        state,
        [1.0, 2.0, 3.0],
        [0.1, 0.2, 0.3],
        0.5,
        0.05,
        1.5,
        [1.0, -2.0, 0.5],
        1.2,
        0.3,
        -0.1,
        0.25,
        -0.125,
        0.0625,
        [5.0, -1.0, 2.0],
        solve_time_us,
        0,
    )
    return codec.encode(msg)


def heartbeat_frame(codec: MavCodec) -> bytes:
    return codec.encode(mavlink.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3))


def stamped(t_s: float, frame: bytes) -> bytes:
    return STAMP.pack(round(t_s * 1e6)) + frame


def compute(
    scenario: Scenario,
    truth: metrics.Truth,
    statuses: dict[int, metrics.StatusSeries] | None = None,
    counters: dict[str, Any] | None = None,
    mode: metrics.Mode = "lockstep",
    wall_s: float | None = 1.0,
) -> dict[str, Any]:
    return metrics.compute_metrics(
        scenario, truth, statuses or {}, counters or {}, {}, mode, wall_s
    )


def by_sysid(result: dict[str, Any]) -> dict[int, dict[str, Any]]:
    return {v["sysid"]: v for v in result["vehicles"]}


# -- errors -------------------------------------------------------------------------


def test_a_leader_exactly_on_its_path_has_zero_error(tmp_path: Path) -> None:
    scenario = make_scenario([vehicle(1)])
    truth = run_records.read_truth(write_truth(tmp_path / TRUTH_FILE, rows(1, on_path(500))))
    leader = by_sysid(compute(scenario, truth))[1]
    assert leader["samples"] == 500
    assert leader["max_error_m"] == pytest.approx(0.0, abs=1e-12)
    assert leader["final_error_m"] == pytest.approx(0.0, abs=1e-12)
    assert leader["rms_error_last_10s_m"] == pytest.approx(0.0, abs=1e-12)
    assert leader["settling_time_s"] == 0.0
    assert leader["settled"] is True


def test_a_leader_off_its_path_has_the_distance_as_error() -> None:
    scenario = make_scenario([vehicle(1)])
    truth = run_records.truth_from_rows(rows(1, on_path(300, shift=(0.0, 3.0, -4.0))))
    leader = by_sysid(compute(scenario, truth))[1]
    assert leader["max_error_m"] == pytest.approx(5.0)
    assert leader["final_error_m"] == pytest.approx(5.0)
    assert leader["settling_time_s"] is None
    assert leader["settled"] is False


def test_a_follower_offset_by_a_constant_from_its_target_has_that_error() -> None:
    offset = (-2.0, 2.0, 0.0)
    scenario = make_scenario([vehicle(1), vehicle(2, reference=1, offset=offset)])
    # The leader is 1 m off its path: a follower's target is the leader's TRUE position.
    leader = on_path(400, shift=(1.0, 0.0, 0.0))
    miss = np.array([0.6, 0.0, -0.8])
    follower = [np.array(p) + offset + miss for p in leader]
    truth = run_records.truth_from_rows(rows(1, leader) + rows(2, follower))
    result = by_sysid(compute(scenario, truth))
    assert result[1]["final_error_m"] == pytest.approx(1.0)
    assert result[2]["max_error_m"] == pytest.approx(1.0)
    assert result[2]["final_error_m"] == pytest.approx(1.0)
    assert result[2]["rms_error_last_10s_m"] == pytest.approx(1.0)
    assert result[2]["settling_time_s"] is None


def test_a_three_deep_chain_composes_the_offsets_to_the_leaders_true_position() -> None:
    off2, off3, off4 = (-2.0, 2.0, 0.0), (-2.0, -2.0, 1.0), (-1.5, 2.5, -0.5)
    scenario = make_scenario(
        [
            vehicle(1),
            vehicle(2, reference=1, offset=off2),
            vehicle(3, reference=2, offset=off3),
            vehicle(4, reference=3, offset=off4),
        ]
    )
    leader = np.array(on_path(200))
    # UAVs 2 and 3 are far from their slots; 4 sits exactly in its slot of the
    # formation, so its error must not depend on where 3 actually is.
    uav2 = leader + off2 + (10.0, 0.0, 0.0)
    uav3 = leader + np.add(off2, off3) + (0.0, -7.0, 0.0)
    uav4 = leader + np.add(np.add(off2, off3), off4)
    truth = run_records.truth_from_rows(
        rows(1, leader) + rows(2, uav2) + rows(3, uav3) + rows(4, uav4)
    )
    result = by_sysid(compute(scenario, truth))
    assert result[4]["reference_chain"] == [4, 3, 2, 1]
    assert result[4]["max_error_m"] == pytest.approx(0.0, abs=1e-9)
    assert result[3]["max_error_m"] == pytest.approx(7.0)
    assert result[2]["max_error_m"] == pytest.approx(10.0)
    assert metrics.chain_offset_ned_m(scenario, 4) == pytest.approx([-5.5, 2.5, 0.5])


def test_follower_samples_are_matched_to_the_leaders_by_time() -> None:
    """A crash can leave the last step with only some UAVs' rows."""
    offset = (-2.0, 2.0, 0.0)
    scenario = make_scenario([vehicle(1), vehicle(2, reference=1, offset=offset)])
    leader = on_path(100)
    follower = [np.add(p, offset) for p in leader]
    truth = run_records.truth_from_rows(rows(1, leader[:99]) + rows(2, follower))
    errors = metrics.position_errors(scenario, truth)
    assert len(errors[2].t_s) == 99
    assert np.max(errors[2].error_m) == pytest.approx(0.0, abs=1e-12)


def test_a_uav_without_truth_has_undefined_metrics() -> None:
    scenario = make_scenario([vehicle(1), vehicle(2, reference=1)])
    truth = run_records.truth_from_rows(rows(1, on_path(50)))
    result = compute(scenario, truth)
    follower = by_sysid(result)[2]
    assert follower["samples"] == 0
    assert follower["final_error_m"] is None
    assert follower["settling_time_s"] is None
    assert result["formation_rms_error_last_10s_m"] is None
    json.dumps(result, allow_nan=False)


# -- settling, windows, saturation ------------------------------------------------


@pytest.mark.parametrize(
    ("errors", "expected"),
    [
        ([0.1, 0.2, 0.3, 0.4], 0.0),  # always below
        ([0.1, 0.2, 0.3, 0.6], None),  # the last sample is above
        ([2.0, 1.0, 0.4, 0.3], 0.02),  # first sample of the final run below
        ([0.1, 0.6, 0.2, 0.3], 0.02),  # dipped below, went above, came back
        ([2.0, 0.5, 0.4, 0.3], 0.02),  # equal to the threshold is not below
        ([2.0, math.nan, 0.4, 0.3], 0.02),  # NaN is not below
        ([2.0, 0.4, 0.3, math.nan], None),
        ([], None),
    ],
)
def test_settling_time_edge_cases(errors: list[float], expected: float | None) -> None:
    t_s = times(len(errors))
    result = metrics.settling_time_s(t_s, np.array(errors, dtype=np.float64), 0.5)
    if expected is None:
        assert result is None
    else:
        assert result == pytest.approx(expected)


@pytest.mark.parametrize("steps", [1005, 1500, 3000])
def test_the_last_10_s_window_keeps_its_edge_sample_despite_rounding(steps: int) -> None:
    # With t = k * 0.01, t_end - 10 lands just above the edge sample for 1005 steps.
    t_s = times(steps)
    mask = metrics.window_mask(t_s, float(t_s[-1]))
    assert int(mask.sum()) == 1001
    assert t_s[mask][0] == pytest.approx(t_s[-1] - 10.0)


def test_a_run_shorter_than_the_window_is_all_window() -> None:
    short = times(300)
    assert bool(metrics.window_mask(short, float(short[-1])).all())


def test_rms_of_the_last_10_s_per_uav_and_pooled_over_followers() -> None:
    off2, off3 = (-2.0, 2.0, 0.0), (-2.0, -2.0, 0.0)
    scenario = make_scenario(
        [vehicle(1), vehicle(2, reference=1, offset=off2), vehicle(3, reference=1, offset=off3)]
    )
    steps = 1500
    leader = np.array(on_path(steps))
    late = times(steps) >= 4.99 - 1e-9
    # Big errors before the window, constant ones inside it.
    miss2 = np.where(late[:, None], [0.1, 0.0, 0.0], [3.0, 0.0, 0.0])
    miss3 = np.where(late[:, None], [0.0, 0.2, 0.0], [0.0, 4.0, 0.0])
    truth = run_records.truth_from_rows(
        rows(1, leader) + rows(2, leader + off2 + miss2) + rows(3, leader + off3 + miss3)
    )
    result = compute(scenario, truth)
    vehicles = by_sysid(result)
    assert vehicles[2]["rms_error_last_10s_m"] == pytest.approx(0.1)
    assert vehicles[3]["rms_error_last_10s_m"] == pytest.approx(0.2)
    assert vehicles[2]["settling_time_s"] == pytest.approx(4.99)
    assert result["formation_rms_error_last_10s_m"] == pytest.approx(math.sqrt(0.025))
    assert result["formation_settling_time_s"] == pytest.approx(4.99)
    assert result["all_settled"] is True


def test_saturated_fraction_and_peak_inputs_per_axis() -> None:
    scenario = make_scenario(
        [vehicle(1), vehicle(2, reference=1, limits={"a_max_m_s2": [2.0, 3.0, 4.0]})]
    )
    accel_1 = [
        (5.0, 0.0, 0.0),  # at the bound
        (0.0, -5.0 + 5e-7, 0.0),  # within the tolerance of -a_max
        (4.99, 4.99, -4.99),  # close but not at it
        (0.0, 0.0, 0.0),
    ]
    accel_2 = [
        (0.0, 0.0, 4.0),  # the vehicle's own bound, not the default
        (-1.0, 2.5, -3.5),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0),
    ]
    positions = on_path(4)
    truth = run_records.truth_from_rows(rows(1, positions, accel_1) + rows(2, positions, accel_2))
    result = by_sysid(compute(scenario, truth))
    assert result[1]["saturated_fraction"] == pytest.approx(0.5)
    assert result[2]["saturated_fraction"] == pytest.approx(0.25)
    assert result[1]["max_abs_accel_m_s2"] == pytest.approx([5.0, 5.0, 4.99])
    assert result[2]["max_abs_accel_m_s2"] == pytest.approx([1.0, 2.5, 4.0])


# -- run-level numbers ----------------------------------------------------------------


def test_counters_give_setpoints_and_late_or_missed_steps_by_mode() -> None:
    scenario = make_scenario([vehicle(1)])
    truth = run_records.truth_from_rows(rows(1, on_path(200)))
    counters = {
        "steps": 200,
        "plant": {"lockstep_missed_steps": 3},
        "vehicles": {"1": {"setpoints_accepted": 198, "setpoints_clipped": 7}},
        "runner": {"wall_s": 0.5, "late_steps": 11},
    }
    lockstep = compute(scenario, truth, counters=counters, wall_s=None)
    assert lockstep["late_or_missed_steps"] == 3
    assert lockstep["wall_s"] == 0.5
    assert lockstep["real_time_factor"] == pytest.approx(4.0)  # 2 s simulated in 0.5 s
    assert lockstep["steps"] == 200
    assert by_sysid(lockstep)[1]["setpoints_received"] == 198
    assert by_sysid(lockstep)[1]["setpoints_clipped"] == 7
    realtime = compute(scenario, truth, counters=counters, mode="realtime", wall_s=2.0)
    assert realtime["late_or_missed_steps"] == 11
    assert realtime["real_time_factor"] == pytest.approx(1.0)
    bare = compute(scenario, truth, wall_s=None)
    assert bare["late_or_missed_steps"] == 0
    assert bare["wall_s"] is None
    assert bare["real_time_factor"] is None
    assert by_sysid(bare)[1]["setpoints_received"] is None


def test_solve_time_percentiles_and_states_come_from_the_statuses(tmp_path: Path) -> None:
    codec = MavCodec(1, COMPANION_COMPONENT_ID)
    tlog = b"".join(
        stamped(k * DT, status_frame(codec, k * DT, solve_time_us=k + 1, state=k % 2))
        for k in range(100)
    )
    (tmp_path / TLOG_FILE).write_bytes(tlog)
    statuses = run_records.read_statuses(tmp_path / TLOG_FILE)
    scenario = make_scenario([vehicle(1), vehicle(2, reference=1)])
    truth = run_records.truth_from_rows(rows(1, on_path(100)) + rows(2, on_path(100)))
    result = by_sysid(compute(scenario, truth, statuses=dict(statuses)))
    assert result[1]["solve_time_us"] == {"count": 100, "p50": 50.5, "p99": 99.01, "max": 100}
    assert result[1]["status_samples"] == 100
    assert result[1]["status_states"] == {"NO_REFERENCE": 50, "TRACKING": 50}
    assert result[2]["solve_time_us"] == {"count": 0, "p50": None, "p99": None, "max": None}


def test_companion_latency_figures_are_passed_through() -> None:
    scenario = make_scenario([vehicle(1)])
    truth = run_records.truth_from_rows(rows(1, on_path(10)))
    latency = {"count": 10, "p50": 120.0, "p99": 300.0, "max": 310}
    result = metrics.compute_metrics(
        scenario, truth, {}, {}, {1: {"camera_to_setpoint_us": latency}}, "realtime", 1.0
    )
    assert result["vehicles"][0]["camera_to_setpoint_us"] == latency


def test_the_required_keys_are_there_and_nan_becomes_null() -> None:
    scenario = make_scenario([vehicle(1), vehicle(2, reference=1)])
    follower = on_path(50)
    follower[-1] = [math.nan, 0.0, 0.0]  # a diverged state
    truth = run_records.truth_from_rows(rows(1, on_path(50)) + rows(2, follower))
    result = compute(scenario, truth)
    top = {
        "scenario",
        "mode",
        "seed",
        "dt_s",
        "duration_s",
        "steps",
        "wall_s",
        "real_time_factor",
        "late_or_missed_steps",
        "settle_threshold_m",
        "vehicles",
        "formation_rms_error_last_10s_m",
    }
    per_vehicle = {
        "sysid",
        "role",
        "reference_sysid",
        "final_error_m",
        "rms_error_last_10s_m",
        "max_error_m",
        "settling_time_s",
        "max_abs_accel_m_s2",
        "saturated_fraction",
        "solve_time_us",
        "setpoints_received",
    }
    assert top <= result.keys()
    for entry in result["vehicles"]:
        assert per_vehicle <= entry.keys()
    assert result["scenario"] == "case1"
    assert result["settle_threshold_m"] == 0.5
    assert by_sysid(result)[2]["final_error_m"] is None
    assert by_sysid(result)[2]["settling_time_s"] is None
    json.dumps(result, allow_nan=False)


def test_numbers_are_rounded_to_six_significant_digits() -> None:
    scenario = make_scenario([vehicle(1)])
    truth = run_records.truth_from_rows(rows(1, on_path(10, shift=(1.0 / 3.0, 0.0, 0.0))))
    leader = by_sysid(compute(scenario, truth))[1]
    assert leader["final_error_m"] == 0.333333


# -- files --------------------------------------------------------------------------


def test_truth_csv_round_trips_the_plants_rows(tmp_path: Path) -> None:
    original = rows(7, on_path(20), [(0.1 * k, -0.2, 0.3) for k in range(20)])
    truth = run_records.read_truth(write_truth(tmp_path / TRUTH_FILE, original))
    v = truth.vehicles[7]
    assert truth.truncated_rows == 0
    assert v.samples == 20
    assert v.t_s.tolist() == [row[0] for row in original]
    assert v.pos_ned_m.tolist() == [list(row[2:5]) for row in original]
    assert v.accel_m_s2[:, 0].tolist() == [row[8] for row in original]
    assert v.mode[0] == "OFFBOARD"
    assert bool(v.armed.all())


def test_a_cut_last_truth_line_is_dropped_and_counted(tmp_path: Path) -> None:
    path = write_truth(tmp_path / TRUTH_FILE, rows(1, on_path(10)))
    text = path.read_text()
    path.write_text(text[:-7])  # the crash cut the last float short
    truth = run_records.read_truth(path)
    assert truth.truncated_rows == 1
    assert truth.vehicles[1].samples == 9


def test_a_malformed_truth_file_names_the_problem(tmp_path: Path) -> None:
    path = write_truth(tmp_path / TRUTH_FILE, rows(1, on_path(5)))
    lines = path.read_text().split("\n")
    lines[3] = lines[3].replace("OFFBOARD,1", "OFFBOARD")
    path.write_text("\n".join(lines))
    with pytest.raises(ValueError, match=r"truth.csv:4: 12 fields"):
        run_records.read_truth(path)
    path.write_text("t,sysid\n")
    with pytest.raises(ValueError, match="header"):
        run_records.read_truth(path)


def test_statuses_are_split_by_uav_and_other_frames_are_skipped(tmp_path: Path) -> None:
    companions = {s: MavCodec(s, COMPANION_COMPONENT_ID) for s in (1, 2)}
    autopilot = MavCodec(1, AUTOPILOT_COMPONENT_ID)
    records = []
    for k in range(10):
        t = k * DT
        records.append(stamped(t, heartbeat_frame(autopilot)))
        # Only a companion (component 191) reports its formation status.
        records.append(stamped(t, status_frame(autopilot, t, solve_time_us=99)))
        records.append(stamped(t, status_frame(companions[1], t)))
        if k % 2 == 0:
            records.append(stamped(t, status_frame(companions[2], t, solve_time_us=7)))
    (tmp_path / TLOG_FILE).write_bytes(b"".join(records))
    statuses = run_records.read_statuses(tmp_path / TLOG_FILE)
    assert sorted(statuses) == [1, 2]
    assert statuses[1].samples == 10
    assert statuses[2].samples == 5
    assert statuses[1].t_s.tolist() == pytest.approx([k * DT for k in range(10)])
    assert statuses[2].solve_time_us.tolist() == [7] * 5
    one = statuses[1]
    assert one.u_ned_m_s[0].tolist() == [1.0, -2.0, 0.5]
    assert one.s_v_m_s[0] == 0.25
    assert one.s_chi_rad[0] == -0.125
    assert one.s_gamma_rad[0] == 0.0625
    assert one.accel_cmd_m_s2[0].tolist() == [5.0, -1.0, 2.0]
    assert statuses.frames == 35
    assert statuses.integrity() == {
        "frames": 35,
        "truncated_tail_bytes": 0,
        "unparsed_bytes": 0,
        "status_decode_errors": 0,
    }


@pytest.mark.parametrize("keep", [3, 8, 20])
def test_a_truncated_tlog_tail_is_ignored_and_counted(tmp_path: Path, keep: int) -> None:
    codec = MavCodec(3, COMPANION_COMPONENT_ID)
    whole = b"".join(stamped(k * DT, status_frame(codec, k * DT)) for k in range(5))
    tail = stamped(0.05, status_frame(codec, 0.05))[:keep]  # inside the stamp or the frame
    (tmp_path / TLOG_FILE).write_bytes(whole + tail)
    statuses = run_records.read_statuses(tmp_path / TLOG_FILE)
    assert statuses[3].samples == 5
    assert statuses.truncated_tail_bytes == keep
    assert statuses.unparsed_bytes == 0
    assert statuses.frames == 5


def test_bytes_that_are_not_a_frame_end_the_tlog_and_are_counted() -> None:
    codec = MavCodec(3, COMPANION_COMPONENT_ID)
    whole = stamped(0.0, status_frame(codec, 0.0))
    statuses = run_records.statuses_from_tlog(whole + STAMP.pack(10) + b"\x00garbage-bytes")
    assert statuses[3].samples == 1
    assert statuses.unparsed_bytes == 8 + 14


def test_a_corrupted_status_frame_is_counted_not_decoded() -> None:
    codec = MavCodec(3, COMPANION_COMPONENT_ID)
    good = stamped(0.0, status_frame(codec, 0.0))
    bad = bytearray(stamped(0.01, status_frame(codec, 0.01)))
    bad[20] ^= 0xFF  # inside the payload: the CRC no longer matches
    statuses = run_records.statuses_from_tlog(good + bytes(bad))
    assert statuses[3].samples == 1
    assert statuses.decode_errors == 1


def test_a_missing_tlog_gives_no_statuses(tmp_path: Path) -> None:
    statuses = run_records.read_statuses(tmp_path / TLOG_FILE)
    assert len(statuses) == 0


def test_summary_has_a_header_and_a_row_per_uav() -> None:
    scenario = make_scenario([vehicle(1), vehicle(2, reference=1)])
    follower = on_path(100, shift=(0.0, 0.0, 3.0))  # far from its slot: never settles
    truth = run_records.truth_from_rows(rows(1, on_path(100)) + rows(2, follower))
    counters = {"plant": {"lockstep_missed_steps": 2}}
    text = summary.format_summary(compute(scenario, truth, counters=counters, wall_s=0.25))
    lines = text.splitlines()
    assert lines[0].startswith("case1")
    assert "mode=lockstep" in lines[0]
    assert "steps=100" in lines[0]
    assert "wall=0.25 s" in lines[0]
    assert "real-time factor=4.0" in lines[0]
    assert "late/missed steps=2" in lines[0]
    assert "settle_s" in lines[1]
    assert "solve_p99_us" in lines[1]
    leader_row, follower_row = lines[2].split(), lines[3].split()
    assert leader_row[:4] == ["1", "leader", "-", "0.00"]
    assert follower_row[:4] == ["2", "follower", "1", "never"]
    assert "formation RMS error" in lines[4]


# -- a real run -----------------------------------------------------------------------


def write_inmemory_run(run_dir: Path, scenario: Scenario) -> None:
    """Fly ``scenario`` in memory and leave its records the way the plant runner does."""
    formation = InMemoryFormation.from_scenario(scenario)
    formation.run()
    plant = formation.plant
    run_dir.mkdir(parents=True, exist_ok=True)
    write_truth(run_dir / TRUTH_FILE, plant.truth_rows)
    (run_dir / TLOG_FILE).write_bytes(b"".join(plant.tlog))
    (run_dir / COUNTERS_FILE).write_text(json.dumps(plant.counters_dict()))


@pytest.fixture(scope="module")
def case1_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Scenario, Path]:
    scenario = make_scenario(duration_s=8.0)
    run_dir = tmp_path_factory.mktemp("case1-run")
    write_inmemory_run(run_dir, scenario)
    return scenario, run_dir


def test_a_real_case1_run_settles_and_every_uav_is_accounted_for(
    case1_run: tuple[Scenario, Path],
) -> None:
    scenario, run_dir = case1_run
    result = metrics_files.run_metrics(run_dir, scenario, "lockstep", wall_s=2.0)
    vehicles = by_sysid(result)
    assert sorted(vehicles) == [1, 2, 3, 4]
    assert result["steps"] == 800
    assert result["late_or_missed_steps"] == 0
    assert result["tlog"]["truncated_tail_bytes"] == 0
    assert result["tlog"]["status_decode_errors"] == 0
    leader = vehicles[1]
    assert leader["settling_time_s"] is not None
    assert 0.0 < leader["settling_time_s"] < 8.0
    assert leader["final_error_m"] < 0.5
    assert vehicles[4]["reference_chain"] == [4, 3, 1]
    for v in vehicles.values():
        assert v["samples"] == 800
        assert v["status_samples"] == 800
        assert v["solve_time_us"]["count"] == 800
        assert v["setpoints_received"] == 800
        assert 0.0 <= v["saturated_fraction"] < 1.0
    # The applied input's peak is the commanded one's (read from another file), and the
    # commands, before the plant's clip, stay within the companions' saturation.
    statuses = run_records.read_statuses(run_dir / TLOG_FILE)
    for sysid, v in vehicles.items():
        peak = np.max(np.abs(statuses[sysid].accel_cmd_m_s2), axis=0)
        assert v["max_abs_accel_m_s2"] == pytest.approx(peak, rel=1e-5)  # 6 digits
    assert_inputs_as_commanded(
        scenario,
        run_records.read_truth(run_dir / TRUTH_FILE),
        statuses,
        run_records.read_counters(run_dir / COUNTERS_FILE),
    )
    assert result["formation_rms_error_last_10s_m"] is not None
    path = metrics_files.write_metrics(run_dir, result)
    assert json.loads(path.read_text()) == result


def test_a_real_tlog_cut_mid_record_loses_only_its_last_record(
    case1_run: tuple[Scenario, Path], tmp_path: Path
) -> None:
    _, run_dir = case1_run
    data = (run_dir / TLOG_FILE).read_bytes()
    complete = run_records.statuses_from_tlog(data)
    cut = run_records.statuses_from_tlog(data[:-5])
    assert cut.truncated_tail_bytes > 0
    assert cut.frames == complete.frames - 1
    lost = sum(complete[s].samples - cut[s].samples for s in complete)
    assert lost in (0, 1)


def test_input_chatter_is_the_rms_step_to_step_change_over_the_last_10_s() -> None:
    t = np.arange(0, 3000) * 0.01  # 30 s
    accel = np.zeros((3000, 3))
    accel[:, 0] = np.where(np.arange(3000) % 2 == 0, 1.0, -1.0)  # +-1 every step on x
    accel[t < 15.0, 1] = 5.0  # a jump before the window (from 19.99 s) does not count
    # each pair in the window changes x by 2 and nothing else: sqrt(4 / 3)
    assert metrics.input_chatter_m_s2(t, accel, t_end_s=float(t[-1])) == pytest.approx(
        math.sqrt(4.0 / 3.0)
    )
    assert metrics.input_chatter_m_s2(t, np.ones((3000, 3)), float(t[-1])) == 0.0
    assert metrics.input_chatter_m_s2(t[:1], accel[:1], float(t[0])) is None
