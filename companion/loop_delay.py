"""How late this companion's commands act: measured from the autopilot's echo of them.

A command is computed on the telemetry of one stamp and acts on the vehicle
later: the telemetry's trip down, the computation, the setpoint's trip up,
and whatever the links add (delay, jitter, a lost setpoint held over). An
autopilot reports the setpoint it is flying in POSITION_TARGET_LOCAL_NED,
stamped with its own ``time_boot_ms`` (PX4 streams it; so does this project's
plant). The echo's acceleration is the command's float32 triple, to the bit,
so it names the command and the stamp it answered; the echo's stamp, less
one control period (the setpoint that is echoed after a step was flown over
that step), is when it acted. The delay is the median of the last
``SAMPLES`` such measurements: late enough to skip an echo lost or stale,
quick enough to follow a link that changes.

Pure: stamps in, a delay out; no clock. An autopilot that never echoes
(ArduPlane flies attitude targets) leaves the delay at 0, and the controller
acts on the telemetry as it is.
"""

from __future__ import annotations

import struct
from collections import deque
from statistics import median

SAMPLES = 9
"""Measurements the delay is the median of."""
MIN_SAMPLES = 3
"""Measurements before any delay is reported (0 until then)."""
MAX_DELAY_S = 0.5
"""A longer measurement is taken as a mismatch (a repeated command matched to an old
echo), not a delay."""
_F32 = struct.Struct("<3f")


class LoopDelay:
    def __init__(self, control_period_s: float, history: int = 256) -> None:
        self._period_s = control_period_s
        self._sent: deque[tuple[bytes, float]] = deque(maxlen=history)
        self._samples: deque[float] = deque(maxlen=SAMPLES)
        self.matched = 0
        """Echoes that named a command this companion sent."""
        self.unmatched = 0
        """Echoes that did not (another sender's setpoint, or one older than the history)."""

    def sent(self, time_s: float, accel_ned_m_s2: tuple[float, float, float]) -> None:
        """The command answering the telemetry of ``time_s`` went out with this NED
        acceleration (the setpoint's afx, afy, afz)."""
        self._sent.append((_F32.pack(*accel_ned_m_s2), time_s))

    def echoed(self, stamp_s: float, accel_ned_m_s2: tuple[float, float, float]) -> None:
        """The autopilot flew this acceleration over the period before ``stamp_s``."""
        key = _F32.pack(*accel_ned_m_s2)
        for sent_key, time_s in reversed(self._sent):
            if sent_key == key and time_s <= stamp_s:
                delay = stamp_s - self._period_s - time_s
                if delay <= MAX_DELAY_S:
                    self._samples.append(max(0.0, delay))
                    self.matched += 1
                    return
                break
        self.unmatched += 1

    def delay_s(self) -> float:
        """How long after the telemetry it answered a command acts, s (0 until measured)."""
        if len(self._samples) < MIN_SAMPLES:
            return 0.0
        return float(median(self._samples))
