"""Camera model: which neighbours each UAV sees, and the noisy bearing it measures.

Pure: states in, detections out; the noise comes from the scenario-seeded
``numpy.random.Generator`` the caller passes.

Geometry is in the observer's body frame, which in this kinematic model is
its velocity frame (see mavlink_dialect/setpoint.py):
``azimuth = atan2(y_b, x_b)`` (positive right),
``elevation = atan2(-z_b, hypot(x_b, y_b))`` (positive up).

A neighbour is detected when its true range lies in [range_min, range_max]
and its true azimuth and elevation lie within the field-of-view half-angles,
and the dropout draw keeps it. A neighbour out of range is counted as such
(whatever its bearing); one in range but outside the field of view is
counted as outside the field of view. Noise is added after the checks:
Gaussian on range (clamped at 0), azimuth (wrapped into (-pi, pi]) and
elevation (clamped to [-pi/2, pi/2]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl_plant.config import CameraConfig
from sitl_plant.dynamics import FloatArray


@dataclass(frozen=True, slots=True)
class Detection:
    """One noisy detection of ``detected`` by ``observer`` (0-based vehicle indices)."""

    observer: int
    detected: int
    range_m: float
    azimuth_rad: float
    elevation_rad: float


@dataclass(frozen=True, slots=True)
class FrameCounts:
    """Neighbour pairs of one camera frame of the whole fleet, by outcome."""

    detected: int
    outside_fov: int
    outside_range: int
    dropped: int


def body_axes(chi_rad: FloatArray, gamma_rad: FloatArray) -> FloatArray:
    """Velocity-frame axes of every UAV as rows: (N, 3 axes, 3 NED components)."""
    cc, sc = np.cos(chi_rad), np.sin(chi_rad)
    cg, sg = np.cos(gamma_rad), np.sin(gamma_rad)
    zero = np.zeros_like(cc)
    x_v = np.stack([cg * cc, cg * sc, -sg], axis=-1)
    y_v = np.stack([-sc, cc, zero], axis=-1)
    z_v = np.stack([sg * cc, sg * sc, cg], axis=-1)
    return np.stack([x_v, y_v, z_v], axis=-2)


def true_bearings(states: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Range, azimuth and elevation of every UAV j seen from every UAV i: (N, N) each."""
    pos = states[:, 0:3]
    rel = pos[np.newaxis, :, :] - pos[:, np.newaxis, :]
    axes = body_axes(states[:, 4], states[:, 5])
    body = np.einsum("ikc,ijc->ijk", axes, rel)
    horizontal = np.hypot(body[..., 0], body[..., 1])
    rng = np.sqrt(horizontal**2 + body[..., 2] ** 2)
    return rng, np.arctan2(body[..., 1], body[..., 0]), np.arctan2(-body[..., 2], horizontal)


def camera_frame(
    states: FloatArray, camera: CameraConfig, rng: np.random.Generator
) -> tuple[list[Detection], FrameCounts]:
    """Detections of one frame of every UAV's camera, observers in index order."""
    n = len(states)
    ranges, azimuths, elevations = true_bearings(states)
    others = ~np.eye(n, dtype=bool)
    in_range = others & (ranges >= camera.range_min_m) & (ranges <= camera.range_max_m)
    in_fov = (np.abs(azimuths) <= math.radians(camera.fov_azimuth_half_deg)) & (
        np.abs(elevations) <= math.radians(camera.fov_elevation_half_deg)
    )
    visible = in_range & in_fov
    observers, detected = np.nonzero(visible)
    kept = np.ones(len(observers), dtype=bool)
    if camera.dropout_probability > 0.0:
        kept = rng.random(len(observers)) >= camera.dropout_probability
    observers, detected = observers[kept], detected[kept]
    noise = rng.standard_normal((len(observers), 3))
    r = np.maximum(ranges[observers, detected] + camera.range_sigma_m * noise[:, 0], 0.0)
    az = azimuths[observers, detected] + camera.angle_sigma_rad * noise[:, 1]
    az = np.mod(az + np.pi, 2 * np.pi) - np.pi
    az[az == -np.pi] = np.pi
    el = np.clip(
        elevations[observers, detected] + camera.angle_sigma_rad * noise[:, 2],
        -np.pi / 2,
        np.pi / 2,
    )
    detections = [
        Detection(i, j, ri, ai, ei)
        for i, j, ri, ai, ei in zip(
            observers.tolist(), detected.tolist(), r.tolist(), az.tolist(), el.tolist(), strict=True
        )
    ]
    counts = FrameCounts(
        detected=len(detections),
        outside_fov=int(np.count_nonzero(in_range & ~in_fov)),
        outside_range=int(np.count_nonzero(others & ~in_range)),
        dropped=int(np.count_nonzero(~kept)),
    )
    return detections, counts
