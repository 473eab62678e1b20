"""When the plant steps: lockstep gating and real-time pacing, with time as an argument.

* ``LockstepGate``: a step starts only when every awaited companion has
  answered the previous one, or when the wall-clock deadline has passed (the
  owing vehicles are then counted as missed).
* ``RealTimePacer``: step k is due at ``start + k dt`` of the wall clock; a
  step that runs more than one step period after it was due is late
  (counted). A late plant catches up by stepping without waiting.
"""

from __future__ import annotations


class LockstepGate:
    def __init__(self, step_timeout_s: float) -> None:
        self.step_timeout_s = step_timeout_s
        self._deadline_s = 0.0

    def begin_step(self, now_s: float) -> None:
        self._deadline_s = now_s + self.step_timeout_s

    def wait_s(self, pending: list[int], now_s: float) -> float | None:
        """Seconds to wait for more answers; None when the step may start (answered or
        past its deadline: then ``timed_out`` tells which)."""
        if not pending or now_s >= self._deadline_s:
            return None
        return self._deadline_s - now_s

    def timed_out(self, pending: list[int], now_s: float) -> bool:
        return bool(pending) and now_s >= self._deadline_s


class RealTimePacer:
    def __init__(self, dt_s: float, start_s: float) -> None:
        self.dt_s = dt_s
        self.start_s = start_s
        self.steps = 0
        self.late_steps = 0
        self.max_lag_s = 0.0

    def due_s(self) -> float:
        return self.start_s + self.steps * self.dt_s

    def wait_s(self, now_s: float) -> float:
        """Seconds until the next step is due (<= 0: step now)."""
        return self.due_s() - now_s

    def stepped(self, now_s: float) -> None:
        lag = now_s - self.due_s()
        self.max_lag_s = max(self.max_lag_s, lag)
        if lag > self.dt_s:
            self.late_steps += 1
        self.steps += 1
