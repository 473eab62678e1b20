"""Process models beyond the paper's constant velocity, and the one a configuration names.

:class:`ConstantAccelerationModel` is the neighbour's NED position, velocity
and acceleration (9 states) with piecewise-constant white jerk: over a
prediction of dt the neighbour's jerk is an unknown constant of standard
deviation sigma_j per axis, so a prediction moves the state by ``G j`` with
``G = [dt^3/6 I; dt^2/2 I; dt I]`` and ``Q = sigma_j^2 G G^T`` -- the
constant-velocity model's discrete white acceleration (companion/estimator.py)
one derivative up. The paper's cases fly a reference that accelerates all the
time (case 2's path turns at 1.25 m/s^2); the constant-velocity model sees that
acceleration only as noise, so its velocity estimate lags, and a follower with
it (issue 12).

:func:`process_model` builds the model ``estimator.process_model`` names.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.config import EstimatorConfig
from companion.estimator import ConstantVelocityModel, FloatArray, ProcessModel


@dataclass(frozen=True, slots=True)
class ConstantAccelerationModel:
    """Constant acceleration with piecewise-constant white jerk per axis.

    State ``[x, y, z, vx, vy, vz, ax, ay, az]`` (NED m, m/s, m/s^2).
    """

    jerk_noise_std_m_s3: float
    """sigma_j, m/s^3."""
    initial_accel_std_m_s2: float
    """1-sigma of each acceleration component of a new track (its mean is zero), m/s^2."""

    def __post_init__(self) -> None:
        for name in ("jerk_noise_std_m_s3", "initial_accel_std_m_s2"):
            value = getattr(self, name)
            if not (value > 0.0 and np.isfinite(value)):
                raise ValueError(f"{name} must be positive and finite")

    @property
    def dim(self) -> int:
        """Nine states."""
        return 9

    @property
    def position_indices(self) -> tuple[int, int, int]:
        """x, y, z first."""
        return (0, 1, 2)

    @property
    def velocity_indices(self) -> tuple[int, int, int]:
        """vx, vy, vz next."""
        return (3, 4, 5)

    @property
    def acceleration_indices(self) -> tuple[int, int, int]:
        """ax, ay, az last."""
        return (6, 7, 8)

    def F(self, dt_s: float) -> FloatArray:
        """``[[I, dt I, dt^2/2 I], [0, I, dt I], [0, 0, I]]`` (``expm`` of the chain of
        integrators over dt)."""
        return np.kron(
            np.array([[1.0, dt_s, 0.5 * dt_s * dt_s], [0.0, 1.0, dt_s], [0.0, 0.0, 1.0]]),
            np.eye(3),
        )

    def Q(self, dt_s: float) -> FloatArray:
        """``sigma_j^2 G G^T``, ``G = [dt^3/6; dt^2/2; dt]`` per axis."""
        g = [dt_s**3 / 6.0, dt_s**2 / 2.0, dt_s]
        block = np.array([[gi * gj for gj in g] for gi in g])
        return np.kron(block, np.eye(3)) * self.jerk_noise_std_m_s3**2

    def initial_covariance(
        self, position_cov_m2: FloatArray, velocity_std_m_s: float
    ) -> FloatArray:
        """Block diagonal: position block as given, velocity ``std^2 I``, acceleration
        ``initial_accel_std^2 I``."""
        p = np.zeros((9, 9))
        p[:3, :3] = position_cov_m2
        p[3:6, 3:6] = np.eye(3) * velocity_std_m_s**2
        p[6:, 6:] = np.eye(3) * self.initial_accel_std_m_s2**2
        return p


def process_model(config: EstimatorConfig) -> ProcessModel:
    """The model ``config.process_model`` names, with its noise parameters."""
    if config.process_model == "constant_acceleration":
        return ConstantAccelerationModel(config.jerk_sigma_m_s3, config.initial_accel_sigma_m_s2)
    return ConstantVelocityModel(config.accel_sigma_m_s2)
