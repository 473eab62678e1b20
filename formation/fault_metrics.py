"""What faults did to each UAV: time in failsafe, coasting and lost, and recovery from events.

* ``time_in_failsafe_s`` -- the setpoint-loss failsafe intervals the plant
  recorded (``counters.json``, ``vehicles[sysid].failsafe_intervals_s``); one
  still open at the end counts to the end of the run.
* ``time_coasting_s`` / ``time_lost_s`` -- from the companion's
  FORMATION_STATUS stream (the tlog): each status stands for the time until
  the next one, at most ``STATUS_GAP_CAP_S`` (statuses lost on an impaired
  uplink leave gaps; a dead companion sends none, and its last state must not
  fill the silence).
* ``link_loss_fraction`` -- per channel, what was lost over what was sent.
* ``events`` -- each scripted event of that UAV with ``recovery_s``: the time
  from the event's end until the UAV's formation error is below the settling
  threshold (strictly) and stays below for ``RECOVERY_HOLD_S`` or to the end
  of the run; 0.0 if it already is, None if never.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from formation.run_records import StatusSeries
from mavlink_dialect.generated import formation as mavlink
from sitl_plant.events import EventConfig, event_end_s

STATUS_GAP_CAP_S = 0.1
"""A FORMATION_STATUS stands for at most this long."""
if TYPE_CHECKING:  # formation.metrics imports this module
    from formation.metrics import ErrorSeries

RECOVERY_HOLD_S = 1.0
"""Back below the threshold means staying there this long (or to the end of the run)."""


def time_in_failsafe_s(intervals: Sequence[Sequence[float | None]], t_end_s: float) -> float:
    total = 0.0
    for start, end in intervals:
        if start is not None:
            total += (t_end_s if end is None else end) - start
    return total


def status_durations_s(status: StatusSeries) -> npt.NDArray[np.float64]:
    """How long each FORMATION_STATUS stands for: until the next one, between 0 and
    ``STATUS_GAP_CAP_S`` (in real time a companion's step time can step back a little
    when fresh telemetry corrects its extrapolated clock: never a negative time); the
    last one for nothing."""
    return np.clip(np.diff(status.t_s, append=status.t_s[-1]), 0.0, STATUS_GAP_CAP_S)


def time_in_state_s(status: StatusSeries | None, state: int) -> float:
    if status is None or status.samples == 0:
        return 0.0
    return float(np.sum(status_durations_s(status)[status.state == state]))


def recovery_s(errors: ErrorSeries, end_s: float, threshold_m: float) -> float | None:
    """Time from ``end_s`` until the error is back below ``threshold_m`` (held)."""
    t, error = errors.t_s, errors.error_m
    below = error < threshold_m  # NaN is not below
    after = np.flatnonzero(t >= end_s - 1e-9)
    if len(after) == 0:
        return None
    first = int(after[0])
    above = np.flatnonzero(~below[first:]) + first
    for i in after:
        if not below[i] or (i > first and below[i - 1]):
            continue  # not where a stretch below the threshold begins
        later = above[above > i]
        if len(later) == 0 or t[later[0]] - t[i] >= RECOVERY_HOLD_S - 1e-9:
            return max(0.0, float(t[i]) - end_s)
    return None


def link_loss_fraction(links: Mapping[str, Any]) -> dict[str, float | None]:
    """Each channel's lost datagrams (randomly, in bursts, in the queue, in outages) over
    those sent; None for a channel that carried nothing."""
    out = {}
    for name, c in sorted(links.items()):
        lost = sum(int(c.get(k, 0)) for k in ("lost_random", "lost_burst", "lost_queue"))
        lost += int(c.get("lost_outage", 0))
        sent = int(c.get("sent", 0))
        out[name] = _round(lost / sent) if sent else None
    return out


def fault_metrics(
    sysid: int,
    errors: ErrorSeries,
    status: StatusSeries | None,
    vehicle_counters: Mapping[str, Any],
    links: Mapping[str, Any],
    events: Sequence[EventConfig],
    threshold_m: float,
    t_end_s: float,
) -> dict[str, Any]:
    """The fault figures of UAV ``sysid`` (``metrics.json``, per vehicle); ``links`` is
    its ``counters.json`` ``links`` entry."""
    failsafe = time_in_failsafe_s(vehicle_counters.get("failsafe_intervals_s", []), t_end_s)
    return {
        "link_loss_fraction": link_loss_fraction(links),
        "time_in_failsafe_s": _round(failsafe),
        "time_coasting_s": _round(time_in_state_s(status, mavlink.FORMATION_STATE_COASTING)),
        "time_lost_s": _round(time_in_state_s(status, mavlink.FORMATION_STATE_LOST)),
        "events": [
            {
                "kind": e.kind,
                "t_s": e.t_s,
                "end_s": event_end_s(e),
                "recovery_s": _round(recovery_s(errors, event_end_s(e), threshold_m)),
            }
            for e in events
            if e.uav == sysid and e.t_s < t_end_s
        ],
    }


def _round(value: float | None) -> float | None:
    """Step times are k * dt in floating point: 6 decimals say what is meant."""
    return None if value is None else round(value, 6)
