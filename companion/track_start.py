"""A new track's position and velocity from several detections (generalised least squares).

One detection gives a position and no velocity: a filter started from it
begins at zero velocity with a wide prior, takes large corrections while it is
young, and a start in the middle of a manoeuvre was the root of restart
cascades. Here each detection ``i`` is an inverse-measured position ``z_i``
with covariance ``C_i`` (the camera's noise through the inverse measurement's
Jacobian) at image time ``t_i``; with ``d_i = t_i - t_ref`` (``t_ref`` the
newest image time) the model ``z_i = p + d_i v + noise`` is solved for
``theta = (p, v)`` by weighted least squares, with a zero-mean velocity prior of
standard deviation ``velocity_prior_std_m_s`` that keeps a short span regular:

    I = sum A_i^T C_i^-1 A_i + diag(0, 0, 0, s^-2, s^-2, s^-2),
    theta = I^-1 sum A_i^T C_i^-1 z_i,  cov(theta) = I^-1,   A_i = [I3, d_i I3].

Pure math: no clock, no I/O; the order of the detections does not matter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Detection:
    """One detection as a position: where the neighbour was, and how well that is known."""

    image_time_s: float
    pos_ned_m: tuple[float, float, float]
    pos_cov_m2: FloatArray
    """3 x 3 covariance of ``pos_ned_m``."""


@dataclass(frozen=True, slots=True)
class TrackStart:
    """The fitted state at the newest detection's time."""

    time_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    covariance: FloatArray
    """6 x 6 covariance of (position, velocity)."""


def fit_track_start(detections: list[Detection], velocity_prior_std_m_s: float) -> TrackStart:
    """The least-squares position and velocity through ``detections`` (at least one)."""
    if not detections:
        raise ValueError("a track starts from at least one detection")
    t_ref = max(d.image_time_s for d in detections)
    info = np.zeros((6, 6))
    rhs = np.zeros(6)
    eye = np.eye(3)
    for d in detections:
        a = np.hstack((eye, (d.image_time_s - t_ref) * eye))
        w = np.linalg.inv(d.pos_cov_m2)
        aw = a.T @ w
        info += aw @ a
        rhs += aw @ np.asarray(d.pos_ned_m)
    prior = velocity_prior_std_m_s**-2
    info[3, 3] += prior
    info[4, 4] += prior
    info[5, 5] += prior
    cov = np.linalg.inv(info)
    cov = 0.5 * (cov + cov.T)
    theta = cov @ rhs
    p = theta.tolist()
    return TrackStart(t_ref, (p[0], p[1], p[2]), (p[3], p[4], p[5]), cov)
