"""Fixed-wing point-mass kinematics of the paper's Eq. (1), integrated by RK4.

State of each UAV: ``[x, y, z, v, chi, gamma]`` (NED metres, m/s, course and
flight-path angle in radians, gamma positive climbing). Input: the paper's
``(a_x, a_y, a_z)`` in m/s^2, already bounded by Eq. (2) and held constant
over the step (zero-order hold)::

    xdot = v cos(g) cos(chi)   ydot = v cos(g) sin(chi)   zdot = -v sin(g)
    vdot = a_x                 chidot = a_z / V           gdot = -a_y / V

with ``V = max(v, v_min)``: the paper's cases start at v = 0, where Eq. (1)
divides by zero. Speed never goes negative: a stage sees ``max(v, 0)`` and
the step's result is clamped at 0. chi is not wrapped here (it is a
continuous integral); telemetry wraps it.

Two implementations with the same arithmetic: plain Python floats for small
fleets and numpy across UAVs for large ones (docs/speed.md: numpy
wins above about ten UAVs).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
NUMPY_ABOVE_UAVS = 10
"""Fleets larger than this are integrated with numpy."""


def _rates(
    v: float, chi: float, g: float, a_x: float, a_y: float, a_z: float, v_min: float
) -> tuple[float, float, float, float, float, float]:
    speed = v if v > 0.0 else 0.0
    guard = v if v > v_min else v_min
    horizontal = speed * math.cos(g)
    return (
        horizontal * math.cos(chi),
        horizontal * math.sin(chi),
        -speed * math.sin(g),
        a_x,
        a_z / guard,
        -a_y / guard,
    )


def rk4_step_one(
    state: list[float], accel: tuple[float, float, float], v_min_m_s: float, dt_s: float
) -> list[float]:
    """One RK4 step of one UAV in plain Python; returns the new state."""
    _x, _y, _z, v, chi, g = state
    a_x, a_y, a_z = accel
    h = 0.5 * dt_s
    k1 = _rates(v, chi, g, a_x, a_y, a_z, v_min_m_s)
    k2 = _rates(v + h * k1[3], chi + h * k1[4], g + h * k1[5], a_x, a_y, a_z, v_min_m_s)
    k3 = _rates(v + h * k2[3], chi + h * k2[4], g + h * k2[5], a_x, a_y, a_z, v_min_m_s)
    k4 = _rates(v + dt_s * k3[3], chi + dt_s * k3[4], g + dt_s * k3[5], a_x, a_y, a_z, v_min_m_s)
    w = dt_s / 6.0
    out = [
        s + w * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
        for s, d1, d2, d3, d4 in zip(state, k1, k2, k3, k4, strict=True)
    ]
    out[3] = max(out[3], 0.0)
    return out


def rates_array(state: FloatArray, accel: FloatArray, v_min_m_s: FloatArray) -> FloatArray:
    """Eq. (1) for every UAV: ``state`` (N, 6), ``accel`` (N, 3) -> (N, 6)."""
    v = state[:, 3]
    speed = np.maximum(v, 0.0)
    guard = np.maximum(v, v_min_m_s)
    g = state[:, 5]
    horizontal = speed * np.cos(g)
    out = np.empty_like(state)
    out[:, 0] = horizontal * np.cos(state[:, 4])
    out[:, 1] = horizontal * np.sin(state[:, 4])
    out[:, 2] = -speed * np.sin(g)
    out[:, 3] = accel[:, 0]
    out[:, 4] = accel[:, 2] / guard
    out[:, 5] = -accel[:, 1] / guard
    return out


def rk4_step_array(
    state: FloatArray, accel: FloatArray, v_min_m_s: FloatArray, dt_s: float
) -> FloatArray:
    """One RK4 step of every UAV with numpy; returns the new (N, 6) state."""
    k1 = rates_array(state, accel, v_min_m_s)
    k2 = rates_array(state + (0.5 * dt_s) * k1, accel, v_min_m_s)
    k3 = rates_array(state + (0.5 * dt_s) * k2, accel, v_min_m_s)
    k4 = rates_array(state + dt_s * k3, accel, v_min_m_s)
    out = state + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    np.maximum(out[:, 3], 0.0, out=out[:, 3])
    return out


def rk4_step(
    state: FloatArray, accel: FloatArray, v_min_m_s: FloatArray, dt_s: float
) -> FloatArray:
    """One RK4 step of the fleet, choosing the faster implementation for its size."""
    if len(state) > NUMPY_ABOVE_UAVS:
        return rk4_step_array(state, accel, v_min_m_s, dt_s)
    rows = state.tolist()
    inputs = accel.tolist()
    guards = v_min_m_s.tolist()
    return np.array(
        [
            rk4_step_one(row, (a[0], a[1], a[2]), guard, dt_s)
            for row, a, guard in zip(rows, inputs, guards, strict=True)
        ],
        dtype=np.float64,
    )


def clip_accel(
    accel: tuple[float, float, float], a_max_m_s2: tuple[float, float, float]
) -> tuple[tuple[float, float, float], bool]:
    """Bound each axis by Eq. (2); say whether anything was clipped."""
    clipped = tuple(max(-limit, min(limit, a)) for a, limit in zip(accel, a_max_m_s2, strict=True))
    return (clipped[0], clipped[1], clipped[2]), clipped != accel


def position_rates(state: FloatArray) -> FloatArray:
    """NED velocity of every UAV (N, 3) from its state (for interpolation)."""
    v = np.maximum(state[:, 3], 0.0)
    g = state[:, 5]
    horizontal = v * np.cos(g)
    return np.stack(
        [horizontal * np.cos(state[:, 4]), horizontal * np.sin(state[:, 4]), -v * np.sin(g)],
        axis=1,
    )
