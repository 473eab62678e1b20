"""Recent states of the fleet, and the fleet's state at a time between steps.

The camera describes the world ``latency_s`` before a frame is delivered,
which is generally not a step time (the paper's 0.004 s inside a 0.01 s
step). Positions are interpolated by cubic Hermite splines through the
states and their NED velocities at the two surrounding steps (exact for the
constant-acceleration straight segments of Eq. 1 up to third order); speed,
course and flight-path angle linearly. Before the first step the fleet is
taken to have been at its initial state.
"""

from __future__ import annotations

import itertools
import math
from collections import deque

import numpy as np

from sitl_plant.dynamics import FloatArray, position_rates


class StateHistory:
    """The last ``depth`` step states, indexed by step number."""

    def __init__(self, dt_s: float, latency_s: float) -> None:
        self._dt_s = dt_s
        depth = math.ceil(latency_s / dt_s) + 2
        self._steps: deque[tuple[int, FloatArray, FloatArray]] = deque(maxlen=depth)

    def push(self, step: int, state: FloatArray) -> None:
        self._steps.append((step, state, position_rates(state)))

    def at(self, time_s: float) -> FloatArray:
        """States of the fleet at ``time_s``, which must not be after the last step."""
        if not self._steps:
            raise ValueError("no state recorded yet")
        first_step, first_state, _ = self._steps[0]
        position = time_s / self._dt_s
        if position <= first_step:
            return first_state
        for (k0, s0, m0), (k1, s1, m1) in itertools.pairwise(self._steps):
            if k0 <= position <= k1:
                return _interpolate(s0, m0, s1, m1, (position - k0) / (k1 - k0), self._dt_s)
        last_step, last_state, _ = self._steps[-1]
        if position - last_step > 1e-9:
            raise ValueError(f"t = {time_s} s is after the last step")
        return last_state


def _interpolate(
    s0: FloatArray, m0: FloatArray, s1: FloatArray, m1: FloatArray, u: float, h: float
) -> FloatArray:
    u2, u3 = u * u, u * u * u
    h00 = 2 * u3 - 3 * u2 + 1
    h10 = u3 - 2 * u2 + u
    h01 = -2 * u3 + 3 * u2
    h11 = u3 - u2
    out = s0 + u * (s1 - s0)
    out[:, 0:3] = h00 * s0[:, 0:3] + h10 * h * m0 + h01 * s1[:, 0:3] + h11 * h * m1
    return np.asarray(out)
