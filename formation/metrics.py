"""Computing a run's metrics: formation errors, settling, input saturation, solve times.

Pure: it takes the arrays ``formation.run_records`` reads from a run's files
and computes plain numbers from them; it runs nothing, reads no file and no
clock. ``formation.metrics_files`` reads a run directory, computes with this
module and writes ``metrics.json``; ``formation.summary`` formats the result.

Definitions (paper Section 4, Fig. 9):

* The leader's error is its distance from the desired path ``p_d(t)`` at the
  row's time. A follower's error is its distance from the leader's *true*
  position plus the offsets along its reference chain: UAV 4 follows 3
  follows 1, so its target is ``p_1 + offset_3 + offset_4``. So a follower's
  error measures the formation's geometry, whatever its neighbour does. An
  offset in ``offset_frame: reference_velocity`` is turned by its reference's
  *true* course through the same lag as the companion's (``offset_course_filter_s``,
  companion/offsets.py): ``p_1 + R(chi_f1) offset_3 + R(chi_f3) offset_4``. The designed chain
  counts, whatever reference ``reference_selection: auto`` has in use.
* "Below the threshold" is strict: ``error < settle_threshold_m``; an error
  equal to the threshold is outside the band, and NaN is never below.
  ``settling_time_s`` is the time of the first sample from which the error
  stays below the threshold to the end, None if the last sample is not below
  it. A UAV below at every sample, the first included, gets 0.0 and
  ``started_settled`` true: it never had to converge, so its 0.0 is no
  result of the controller. ``initial_error_m`` is the error at the first
  sample.
* ``rms_error_last_10s_m`` is over the samples with ``t >= t_end - 10 s``
  (all of them in a shorter run); ``t_end`` is the last time in the truth.
  ``formation_rms_error_last_10s_m`` pools the followers' samples of that
  window only: the leader's error is its tracking of the desired path, not
  the formation's geometry (it is reported per vehicle).
* A step is saturated when any axis of the applied input is within
  ``SATURATION_TOLERANCE_M_S2`` of its Eq. (2) bound in force at that step:
  the scenario's, replaced from the time of each PARAM_VALUE of
  ``FORM_AX_MAX`` / ``FORM_AY_MAX`` / ``FORM_AZ_MAX`` the vehicle sent (a ground
  station's PARAM_SET), as the tlog records them. Without a tlog's
  ``StatusLog`` the scenario's bounds are used throughout.
* ``input_chatter_m_s2`` is how much the applied input jumps from one step to the
  next over the same last 10 s: sqrt(mean over the window's consecutive samples and
  the three axes of (a_k - a_{k-1})^2), in m/s^2. A sliding-mode sign() term that
  chatters at the sampling rate shows here; a smooth command is near 0.
* ``wall_s`` and ``real_time_factor`` are the flight's: the plant's wall time
  from its first step to its last, so they leave out start-up (process
  starts, imports, waiting for the companions) and shutdown.
  ``command_wall_s`` and ``command_real_time_factor`` are the whole command's,
  when its caller gives the time.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from companion.core import desired_path
from companion.offsets import filtered_courses, rotate_by
from formation.fault_metrics import fault_metrics, status_durations_s
from formation.run_records import (
    BoundValue,
    FloatArray,
    StatusLog,
    StatusSeries,
    Truth,
    VehicleTruth,
)
from formation.scenario import Scenario, companion_config
from mavlink_dialect.generated import formation as mavlink

Mode = Literal["lockstep", "realtime"]

RMS_WINDOW_S = 10.0
"""The steady-state window at the end of a run."""
SATURATION_TOLERANCE_M_S2 = 1e-6
"""An input this close to its bound counts as saturated. A command the companion
saturated reaches the plant as float32 NED components and is turned back into
the velocity frame there, so it lands a few 1e-7 inside the bound, not on it."""
SIGNIFICANT_DIGITS = 6
_TIME_TOLERANCE_S = 1e-9
"""Step times are ``k * dt`` in floating point: a window edge must not drop a sample."""

_FORMATION_STATE_NAMES: dict[int, str] = {
    int(k): str(v.name).removeprefix("FORMATION_STATE_")
    for k, v in mavlink.enums["FORMATION_STATE"].items()
    if str(v.name) != "FORMATION_STATE_ENUM_END"
}


# -- errors -----------------------------------------------------------------------


@dataclass(frozen=True)
class ErrorSeries:
    """One UAV's formation error at its truth samples."""

    sysid: int
    t_s: FloatArray
    target_ned_m: FloatArray
    """(n, 3) where the UAV should be, NED m."""
    error_m: FloatArray
    """Distance from the target, m."""


def reference_chain(scenario: Scenario, sysid: int) -> tuple[int, ...]:
    """``(sysid, its reference, ..., the leader)``; the scenario has no cycles."""
    reference = {v.sysid: v.reference_sysid for v in scenario.vehicles}
    chain = [sysid]
    while (up := reference[chain[-1]]) is not None:
        chain.append(up)
    return tuple(chain)


def chain_offset_ned_m(scenario: Scenario, sysid: int) -> FloatArray:
    """Sum of the offsets along the chain: the target relative to the chain's leader."""
    offsets = {v.sysid: v.offset_ned_m for v in scenario.vehicles}
    chain = reference_chain(scenario, sysid)
    total = np.zeros(3)
    for member in chain[:-1]:
        total += np.asarray(offsets[member], dtype=np.float64)
    return total


def _turns(scenario: Scenario, sysid: int) -> bool:
    """Does any offset along the chain turn with its reference's velocity?"""
    frames = {v.sysid: v.offset_frame for v in scenario.vehicles}
    return any(frames[m] == "reference_velocity" for m in reference_chain(scenario, sysid)[:-1])


def _turned_chain_target(
    scenario: Scenario, sysid: int, truth: Truth
) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """``(t_s, own positions, targets)`` at the steps every UAV of the chain has a row,
    each offset turned by its reference's true velocity frame where its frame says so;
    None if a UAV of the chain has no truth."""
    chain = reference_chain(scenario, sysid)
    members = [truth.vehicles.get(m) for m in chain]
    if any(m is None for m in members):
        return None
    series = [m for m in members if m is not None]
    t_s = series[0].t_s
    for m in series[1:]:
        t_s = np.intersect1d(t_s, m.t_s)
    rows = [np.searchsorted(m.t_s, t_s) for m in series]
    target = series[-1].pos_ned_m[rows[-1]].copy()
    vehicles = {v.sysid: v for v in scenario.vehicles}
    for k, member in enumerate(chain[:-1]):
        entry = vehicles[member]
        if entry.offset_frame == "ned":
            target += np.asarray(entry.offset_ned_m, dtype=np.float64)
            continue
        ref = series[k + 1]
        chi = np.array(
            filtered_courses(
                t_s.tolist(), ref.chi_rad[rows[k + 1]].tolist(), scenario.offset_course_filter_s
            )
        )
        turned = rotate_by(entry.offset_ned_m, np.cos(chi), np.sin(chi))
        target += np.stack(turned, axis=1)
    return t_s, series[0].pos_ned_m[rows[0]], target


def position_errors(scenario: Scenario, truth: Truth) -> dict[int, ErrorSeries]:
    """Each scenario UAV's error series (empty if it or its chain's leader has no truth)."""
    out = {}
    for v in scenario.vehicles:
        own = truth.vehicles.get(v.sysid)
        if own is None:
            out[v.sysid] = _empty_errors(v.sysid)
            continue
        if v.role == "leader":
            path = desired_path(companion_config(scenario, v.sysid, lockstep=True))
            assert path is not None  # the scenario refuses a leader without a path
            target = np.array([path.position_ned_m(t) for t in own.t_s.tolist()]).reshape(-1, 3)
            t_s, pos = own.t_s, own.pos_ned_m
        elif _turns(scenario, v.sysid):
            turned = _turned_chain_target(scenario, v.sysid, truth)
            if turned is None:
                out[v.sysid] = _empty_errors(v.sysid)
                continue
            t_s, pos, target = turned
        else:
            root = truth.vehicles.get(reference_chain(scenario, v.sysid)[-1])
            if root is None:
                out[v.sysid] = _empty_errors(v.sysid)
                continue
            # Rows of one step share t_s exactly (k * dt); a crash may leave a
            # last step with only some UAVs' rows.
            t_s, mine, theirs = np.intersect1d(own.t_s, root.t_s, return_indices=True)
            target = root.pos_ned_m[theirs] + chain_offset_ned_m(scenario, v.sysid)
            pos = own.pos_ned_m[mine]
        error = np.linalg.norm(pos - target, axis=1) if len(t_s) else np.zeros(0)
        out[v.sysid] = ErrorSeries(v.sysid, t_s, target, error)
    return out


def _empty_errors(sysid: int) -> ErrorSeries:
    return ErrorSeries(sysid, np.zeros(0), np.zeros((0, 3)), np.zeros(0))


def settling_time_s(t_s: FloatArray, error_m: FloatArray, threshold_m: float) -> float | None:
    """Time of the first sample from which ``error < threshold`` (strictly) to the end.

    0.0 if every sample is below (see ``started_settled``); None if the last one
    is not (or there are none). NaN counts as not below.
    """
    if len(error_m) == 0:
        return None
    above = np.flatnonzero(~(error_m < threshold_m))
    if len(above) == 0:
        return 0.0
    last = int(above[-1])
    if last == len(error_m) - 1:
        return None
    return float(t_s[last + 1])


def window_mask(
    t_s: FloatArray, t_end_s: float, window_s: float = RMS_WINDOW_S
) -> npt.NDArray[np.bool_]:
    """Samples with ``t >= t_end - window`` (all of them in a shorter run)."""
    mask: npt.NDArray[np.bool_] = t_s >= t_end_s - window_s - _TIME_TOLERANCE_S
    return mask


def started_settled(error_m: FloatArray, threshold_m: float) -> bool:
    """Below the threshold (strictly) at every sample from the first: a settling
    time of 0.0 that says nothing about convergence."""
    return bool(len(error_m)) and bool(np.all(error_m < threshold_m))


def bounds_in_force(
    t_s: FloatArray, a_max_m_s2: Sequence[float], changes: Sequence[BoundValue] = ()
) -> FloatArray:
    """(n, 3) each step's Eq. (2) bounds: ``a_max_m_s2`` (the scenario's), replaced on
    an axis from each announced value's time on (``changes`` in tlog order)."""
    bounds = np.tile(np.asarray(a_max_m_s2, dtype=np.float64), (len(t_s), 1))
    for change in changes:
        bounds[t_s >= change.t_s - _TIME_TOLERANCE_S, change.axis] = change.a_max_m_s2
    return bounds


def rms(values: FloatArray) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else None


def saturated_fraction(
    accel_m_s2: FloatArray, a_max_m_s2: Sequence[float] | FloatArray
) -> float | None:
    """Fraction of steps with any axis within ``SATURATION_TOLERANCE_M_S2`` of its bound:
    one bound per axis (3,), or per step and axis (n, 3) as ``bounds_in_force`` gives."""
    if len(accel_m_s2) == 0:
        return None
    bound = np.asarray(a_max_m_s2, dtype=np.float64) - SATURATION_TOLERANCE_M_S2
    return float(np.mean(np.any(np.abs(accel_m_s2) >= bound, axis=1)))


def input_chatter_m_s2(t_s: FloatArray, accel_m_s2: FloatArray, t_end_s: float) -> float | None:
    """The applied input's RMS step-to-step change over the last ``RMS_WINDOW_S``:
    sqrt of the mean, over the window's consecutive pairs of samples and the three
    axes, of (a_k - a_{k-1})^2 (issue 12). None with fewer than two samples in it."""
    window = accel_m_s2[window_mask(t_s, t_end_s)]
    if len(window) < 2:
        return None
    return float(np.sqrt(np.mean(np.square(np.diff(window, axis=0)))))


def percentiles(values: npt.NDArray[Any]) -> dict[str, float | int | None]:
    """count, p50, p99 (linear interpolation) and max, as the companions report them."""
    if len(values) == 0:
        return {"count": 0, "p50": None, "p99": None, "max": None}
    p50, p99 = np.percentile(values, [50, 99])
    return {
        "count": len(values),
        "p50": _round(float(p50)),
        "p99": _round(float(p99)),
        "max": int(np.max(values))
        if np.issubdtype(values.dtype, np.integer)
        else _round(float(np.max(values))),
    }


# -- the metrics ------------------------------------------------------------------


def compute_metrics(
    scenario: Scenario,
    truth: Truth,
    statuses: Mapping[int, StatusSeries],
    counters: Mapping[str, Any],
    companion_stats: Mapping[int, Mapping[str, Any]],
    mode: Mode,
    wall_s: float | None = None,
    command_wall_s: float | None = None,
) -> dict[str, Any]:
    """The run's metrics as plain JSON values (floats rounded, None for undefined).

    ``wall_s`` is the flight's wall time; None takes the plant's ``runner.wall_s``.
    ``command_wall_s`` is the whole command's (start-up and shutdown included),
    None if the caller did not time it. ``statuses`` read by ``read_statuses``
    add the tlog's integrity counts under ``"tlog"`` and the input bounds a
    ground station set.
    """
    threshold = scenario.metrics.settle_threshold_m
    errors = position_errors(scenario, truth)
    t_end = truth.t_end_s
    runner = counters.get("runner") or {}
    if wall_s is None:
        wall_s = runner.get("wall_s")
    steps = truth.steps or int(counters.get("steps", 0))
    bound_values = statuses.bounds if isinstance(statuses, StatusLog) else {}
    simulated_s = steps * scenario.dt_s
    vehicles = []
    follower_window: list[FloatArray] = []
    for index, v in enumerate(scenario.vehicles):
        series = errors[v.sysid]
        entry = _vehicle_metrics(
            scenario,
            index,
            series,
            truth.vehicles.get(v.sysid),
            statuses.get(v.sysid),
            counters,
            companion_stats.get(v.sysid),
            t_end,
            bound_values.get(v.sysid, ()),
        )
        entry.update(
            fault_metrics(
                v.sysid,
                series,
                statuses.get(v.sysid),
                (counters.get("vehicles") or {}).get(str(v.sysid)) or {},
                (counters.get("links") or {}).get(str(v.sysid)) or {},
                scenario.events,
                threshold,
                t_end if t_end is not None else 0.0,
            )
        )
        vehicles.append(entry)
        if v.role == "follower" and t_end is not None:
            follower_window.append(series.error_m[window_mask(series.t_s, t_end)])
    if mode == "lockstep":
        late = (counters.get("plant") or {}).get("lockstep_missed_steps", 0)
    else:
        late = runner.get("late_steps", 0)
    settling = [entry["settling_time_s"] for entry in vehicles]
    pooled = np.concatenate(follower_window) if follower_window else np.zeros(0)
    out: dict[str, Any] = {
        "scenario": scenario.name,
        "mode": mode,
        "seed": scenario.seed,
        "dt_s": scenario.dt_s,
        "duration_s": scenario.duration_s,
        "steps": steps,
        "simulated_s": _round(simulated_s),
        "wall_s": _round(wall_s),
        "real_time_factor": _round(simulated_s / wall_s) if wall_s else None,
        "command_wall_s": _round(command_wall_s),
        "command_real_time_factor": (
            _round(simulated_s / command_wall_s) if command_wall_s else None
        ),
        "late_or_missed_steps": int(late),
        "settle_threshold_m": threshold,
        "vehicles": vehicles,
        "formation_rms_error_last_10s_m": _round(rms(pooled)),
        "all_settled": all(s is not None for s in settling),
        "formation_settling_time_s": (
            max(settling) if settling and all(s is not None for s in settling) else None
        ),
        "truth_truncated_rows": truth.truncated_rows,
    }
    if isinstance(statuses, StatusLog):
        out["tlog"] = statuses.integrity()
    return out


def _vehicle_metrics(
    scenario: Scenario,
    index: int,
    errors: ErrorSeries,
    truth: VehicleTruth | None,
    status: StatusSeries | None,
    counters: Mapping[str, Any],
    companion: Mapping[str, Any] | None,
    t_end_s: float | None,
    bound_values: Sequence[BoundValue],
) -> dict[str, Any]:
    v = scenario.vehicles[index]
    error, t_s = errors.error_m, errors.t_s
    n = len(error)
    threshold = scenario.metrics.settle_threshold_m
    settling = _round(settling_time_s(t_s, error, threshold))
    window = error[window_mask(t_s, t_end_s)] if t_end_s is not None else error[:0]
    accel = truth.accel_m_s2 if truth is not None else np.zeros((0, 3))
    bounds = bounds_in_force(
        truth.t_s if truth is not None else np.zeros(0),
        scenario.limits(index).a_max_m_s2,
        bound_values,
    )
    plant = (counters.get("vehicles") or {}).get(str(v.sysid)) or {}
    entry: dict[str, Any] = {
        "sysid": v.sysid,
        "role": v.role,
        "reference_sysid": v.reference_sysid,
        "reference_chain": list(reference_chain(scenario, v.sysid)),
        "samples": n,
        "initial_error_m": _round(float(error[0])) if n else None,
        "final_error_m": _round(float(error[-1])) if n else None,
        "rms_error_last_10s_m": _round(rms(window)),
        "max_error_m": _round(float(np.max(error))) if n else None,
        "settling_time_s": settling,
        "settled": settling is not None,
        "started_settled": started_settled(error, threshold),
        "max_abs_accel_m_s2": (
            [_round(float(a)) for a in np.max(np.abs(accel), axis=0)] if len(accel) else None
        ),
        "saturated_fraction": _round(saturated_fraction(accel, bounds)),
        "input_chatter_m_s2": (
            _round(input_chatter_m_s2(truth.t_s, accel, t_end_s))
            if truth is not None and t_end_s is not None
            else None
        ),
        "a_max_m_s2": [_round(float(a)) for a in bounds[-1]] if len(bounds) else None,
        "a_max_changed": bool(
            np.any(np.abs(bounds - scenario.limits(index).a_max_m_s2) > SATURATION_TOLERANCE_M_S2)
        ),
        "solve_time_us": percentiles(
            status.solve_time_us if status is not None else np.zeros(0, dtype=np.int64)
        ),
        "setpoints_received": _setpoints_received(plant),
        "setpoints_clipped": plant.get("setpoints_clipped"),
        "status_samples": status.samples if status is not None else 0,
        "status_states": _state_counts(status),
        **reference_use(status, scenario.dt_s),
    }
    if companion is not None and "camera_to_setpoint_us" in companion:
        entry["camera_to_setpoint_us"] = companion["camera_to_setpoint_us"]
        entry["camera_arrival_stamp"] = companion.get("camera_arrival_stamp")
    return entry


def _setpoints_received(plant: Mapping[str, Any]) -> int | None:
    """Setpoints the vehicle took, whatever its autopilot: SET_POSITION_TARGET_LOCAL_NED
    (generic, px4) plus SET_ATTITUDE_TARGET (ardupilot); None without counters."""
    accepted = plant.get("setpoints_accepted")
    if accepted is None:
        return None
    return int(accepted) + int(plant.get("attitude_targets_accepted", 0))


_SEEN_STATES = (int(mavlink.FORMATION_STATE_TRACKING), int(mavlink.FORMATION_STATE_LEADER))


def reference_use(status: StatusSeries | None, dt_s: float) -> dict[str, Any]:
    """From the companion's FORMATION_STATUS stream: seconds per reference in use (by
    system id, as a string key), the switches between them, and the seconds its
    reference in use was not seen (every state but TRACKING; none for a leader). A
    sample lasts as ``fault_metrics.status_durations_s`` says, the last one a step."""
    if status is None or status.samples == 0 or len(status.reference_sysid) != status.samples:
        return {"time_per_reference_s": {}, "reference_switches": None, "time_unseen_s": None}
    lasts = status_durations_s(status)
    lasts[-1] = dt_s
    refs = status.reference_sysid
    per_reference = {
        str(int(r)): _round(float(np.sum(lasts[refs == r]))) for r in np.unique(refs) if r != 0
    }
    unseen = ~np.isin(status.state, _SEEN_STATES)
    return {
        "time_per_reference_s": per_reference,
        "reference_switches": int(np.count_nonzero(np.diff(refs) != 0)),
        "time_unseen_s": _round(float(np.sum(lasts[unseen]))),
    }


def _state_counts(status: StatusSeries | None) -> dict[str, int]:
    if status is None:
        return {}
    counts = Counter(int(s) for s in status.state.tolist())
    return {_FORMATION_STATE_NAMES.get(k, str(k)): n for k, n in sorted(counts.items())}


def _round(value: float | None, digits: int = SIGNIFICANT_DIGITS) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return float(f"{value:.{digits}g}")
