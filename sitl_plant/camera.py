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
from typing import NamedTuple

import numpy as np

from sitl_plant.config import CameraConfig
from sitl_plant.dynamics import NUMPY_ABOVE_UAVS, FloatArray


class Detection(NamedTuple):
    """One noisy detection of ``detected`` by ``observer`` (0-based vehicle indices)."""

    observer: int
    detected: int
    range_m: float
    azimuth_rad: float
    elevation_rad: float


class FrameCounts(NamedTuple):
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


def visible_pairs_array(
    states: FloatArray, camera: CameraConfig
) -> tuple[list[tuple[int, int, float, float, float]], int, int]:
    """Pairs in range and field of view (true bearings), outside-FOV and outside-range counts."""
    n = len(states)
    ranges, azimuths, elevations = true_bearings(states)
    others = ~np.eye(n, dtype=bool)
    in_range = others & (ranges >= camera.range_min_m) & (ranges <= camera.range_max_m)
    in_fov = (np.abs(azimuths) <= math.radians(camera.fov_azimuth_half_deg)) & (
        np.abs(elevations) <= math.radians(camera.fov_elevation_half_deg)
    )
    observers, detected = np.nonzero(in_range & in_fov)
    pairs = list(
        zip(
            observers.tolist(),
            detected.tolist(),
            ranges[observers, detected].tolist(),
            azimuths[observers, detected].tolist(),
            elevations[observers, detected].tolist(),
            strict=True,
        )
    )
    outside_fov = int(np.count_nonzero(in_range & ~in_fov))
    return pairs, outside_fov, int(np.count_nonzero(others & ~in_range))


def visible_pairs_python(
    states: FloatArray, camera: CameraConfig
) -> tuple[list[tuple[int, int, float, float, float]], int, int]:
    """``visible_pairs_array`` in plain Python: faster for a few UAVs."""
    rows = states.tolist()
    r_min, r_max = camera.range_min_m, camera.range_max_m
    az_half = math.radians(camera.fov_azimuth_half_deg)
    el_half = math.radians(camera.fov_elevation_half_deg)
    pairs = []
    outside_fov = outside_range = 0
    hypot, atan2, cos, sin = math.hypot, math.atan2, math.cos, math.sin
    for i, (xi, yi, zi, _v, chi, g) in enumerate(rows):
        cc, sc, cg, sg = cos(chi), sin(chi), cos(g), sin(g)
        for j, row in enumerate(rows):
            if j == i:
                continue
            dx, dy, dz = row[0] - xi, row[1] - yi, row[2] - zi
            bx = dx * cg * cc + dy * cg * sc - dz * sg
            by = -dx * sc + dy * cc
            bz = dx * sg * cc + dy * sg * sc + dz * cg
            horizontal = hypot(bx, by)
            r = hypot(horizontal, bz)
            if not r_min <= r <= r_max:
                outside_range += 1
                continue
            az, el = atan2(by, bx), atan2(-bz, horizontal)
            if abs(az) <= az_half and abs(el) <= el_half:
                pairs.append((i, j, r, az, el))
            else:
                outside_fov += 1
    return pairs, outside_fov, outside_range


def camera_frame(
    states: FloatArray, camera: CameraConfig, rng: np.random.Generator
) -> tuple[list[Detection], FrameCounts]:
    """Detections of one frame of every UAV's camera, observers in index order."""
    geometry = visible_pairs_array if len(states) > NUMPY_ABOVE_UAVS else visible_pairs_python
    pairs, outside_fov, outside_range = geometry(states, camera)
    dropped = 0
    if camera.dropout_probability > 0.0 and pairs:
        draws = rng.random(len(pairs)).tolist()
        kept = [p for p, u in zip(pairs, draws, strict=True) if u >= camera.dropout_probability]
        dropped = len(pairs) - len(kept)
        pairs = kept
    noise = rng.standard_normal(3 * len(pairs)).tolist()
    s_r, s_a = camera.range_sigma_m, camera.angle_sigma_rad
    half_pi, pi, tau = math.pi / 2, math.pi, math.tau
    detections = []
    k = 0
    for i, j, r, az, el in pairs:
        a = az + s_a * noise[k + 1]
        if not -pi < a <= pi:
            a = math.remainder(a, tau)
            a = pi if a == -pi else a
        e = el + s_a * noise[k + 2]
        e = e if e > -half_pi else -half_pi  # min(half_pi, max(-half_pi, e)), NaN too
        e = e if e < half_pi else half_pi
        detections.append(Detection(i, j, max(0.0, r + s_r * noise[k]), a, e))
        k += 3
    counts = FrameCounts(len(detections), outside_fov, outside_range, dropped)
    return detections, counts
