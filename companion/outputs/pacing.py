"""A target an output profile sends again only when it moves, and not too often.

ArduPlane's GUIDED_CHANGE_SPEED / _ALTITUDE commands (``ardupilot``) and PX4's
FW_AIRSPD_TRIM writes (``px4``) both go out when the target moved by more than a
deadband from the last one sent, at most once per period, and count what became
of them.
"""

from __future__ import annotations

from collections import Counter

PERIOD_TOLERANCE_S = 1e-6
"""A period that elapsed to within this counts as elapsed (step times are k * dt)."""


class PacedTarget:
    """When to send a target again, and the counts of what was sent."""

    def __init__(self, deadband: float, period_s: float) -> None:
        self.deadband = deadband
        """In the target's own unit (m/s, m)."""
        self.period_s = period_s
        self.last_value: float | None = None
        """The last target sent and not to be repeated (None: send the next one)."""
        self.last_sent_s: float | None = None
        self.results: Counter[str] = Counter()

    def due(self, value: float, now_s: float) -> bool:
        last = self.last_sent_s
        if last is not None and now_s - last < self.period_s - PERIOD_TOLERANCE_S:
            return False
        return self.last_value is None or abs(value - self.last_value) > self.deadband

    def sent(self, value: float, now_s: float) -> None:
        self.last_value = value
        self.last_sent_s = now_s
        self.results["sent"] += 1
