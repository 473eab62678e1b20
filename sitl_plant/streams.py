"""Telemetry stream schedules of one link, counted in simulation steps.

Each stream has an interval in whole steps (at least one); a rate of 0
switches it off. ``SET_MESSAGE_INTERVAL`` changes one stream of one link at
run time; interval 0 restores the configured default, -1 switches it off.
"""

from __future__ import annotations

from mavlink_dialect.generated import formation as mavlink
from sitl_plant.config import StreamRates

STREAM_IDS: dict[str, int] = {
    "heartbeat": mavlink.MAVLINK_MSG_ID_HEARTBEAT,
    "sys_status": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "global_position_int": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "gps_raw_int": mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    "local_position_ned": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "attitude": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "vfr_hud": mavlink.MAVLINK_MSG_ID_VFR_HUD,
    "extended_sys_state": mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "battery_status": mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    "system_time": mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
    "position_target_local_ned": mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "home_position": mavlink.MAVLINK_MSG_ID_HOME_POSITION,
}
STREAM_NAMES = {msg_id: name for name, msg_id in STREAM_IDS.items()}


MAX_INTERVAL_US = 2**31 - 1


def _interval_steps(rate_hz: float, dt_s: float) -> int | None:
    if rate_hz <= 0.0:
        return None
    return max(1, round(1.0 / (rate_hz * dt_s)))


class StreamSchedule:
    """Which streams of one link are due at a step."""

    def __init__(self, rates: StreamRates, dt_s: float) -> None:
        self._dt_s = dt_s
        self._defaults = {name: _interval_steps(getattr(rates, name), dt_s) for name in STREAM_IDS}
        self._intervals = dict(self._defaults)
        self._on: list[tuple[str, int]] = []
        """The streams that are on, with their intervals, in ``STREAM_IDS`` order."""
        self._changed()

    def _changed(self) -> None:
        self._on = [(n, i) for n, i in self._intervals.items() if i is not None]

    def due(self, step: int) -> list[str]:
        return [name for name, interval in self._on if step % interval == 0]

    def interval_us(self, msg_id: int) -> int | None:
        """Current interval of a stream in microseconds; None when off or not a stream."""
        name = STREAM_NAMES.get(msg_id)
        interval = self._intervals.get(name) if name else None
        if interval is None:
            return None
        return min(MAX_INTERVAL_US, round(interval * self._dt_s * 1e6))

    def set_rate_hz(self, name: str, rate_hz: float) -> None:
        """A stream's rate as a parameter sets it: 0 switches it off."""
        self._intervals[name] = _interval_steps(rate_hz, self._dt_s)
        self._changed()

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """Apply SET_MESSAGE_INTERVAL; False when ``msg_id`` is not a stream here or the
        interval is not a number MESSAGE_INTERVAL can report (int32 microseconds)."""
        name = STREAM_NAMES.get(msg_id)
        if name is None or not -1 <= interval_us <= MAX_INTERVAL_US:
            return False
        if interval_us == 0:
            self._intervals[name] = self._defaults[name]
        elif interval_us < 0:
            self._intervals[name] = None
        else:
            self._intervals[name] = max(1, round(interval_us * 1e-6 / self._dt_s))
        self._changed()
        return True
