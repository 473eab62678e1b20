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
counted as outside the field of view.

With ``camera.occlusion`` enabled every UAV's body is a sphere of
``body_radius_m``, and a neighbour j in range and in the field of view of
observer i is occluded (not detected, and not drawn for dropout) when a
nearer UAV k (k not i or j, its range from i strictly below j's; k may be
outside the field of view or closer than ``range_min_m``) covers it: the
angle between the directions i->j and i->k is below k's angular radius
``asin(min(1, body_radius_m / r_k))``. Neighbours at equal range never hide
each other. The test is done on cosines, with the NED relative positions d
(an angle does not depend on the frame): ``dot(d_ij, d_ik) > r_j * t_k``,
``t_k = cos(angular radius) * r_k = sqrt(max(0, r_k^2 - body_radius_m^2))``
(the length of the tangent from i to k's sphere), the same test as the
cosine decreases over [0, pi] and the angular radius lies in [0, pi/2]. A
UAV at the observer's very position has no direction and hides nothing.

Noise is added after the checks:
Gaussian on range (clamped at 0), azimuth (wrapped into (-pi, pi]) and
elevation (clamped to [-pi/2, pi/2]).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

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
    occluded: int
    dropped: int


Pair = tuple[int, int, float, float, float]
"""Observer, detected, true range, azimuth and elevation."""

Around = tuple[float, float, float, float, float]
"""Another UAV seen from an observer: range, tangent length to its sphere, NED relative position."""


class Visible(NamedTuple):
    """Pairs in range and field of view and not occluded (true bearings), and the others."""

    pairs: list[Pair]
    outside_fov: int
    outside_range: int
    occluded: int


BoolArray = npt.NDArray[np.bool_]

OCCLUSION_CHUNK_ELEMENTS = 1 << 15
"""The numpy occlusion test takes about this many (observer, neighbour, blocker) triples at
once (one observer at the least): 256 kB arrays, 2.5x faster than all at once at 64 UAVs."""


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


def tangent_lengths(ranges: FloatArray, body_radius_m: float) -> FloatArray:
    """From an observer to the sphere of a UAV at each range r: cos(its angular radius) * r."""
    result: FloatArray = np.sqrt(np.maximum(ranges * ranges - body_radius_m**2, 0.0))
    return result


def occluded_array(
    positions: FloatArray, ranges: FloatArray, candidates: BoolArray, body_radius_m: float
) -> BoolArray:
    """Which candidate pairs (i, j) of an (N, N) mask a nearer UAV covers (module docstring)."""
    n = len(positions)
    rel = positions[np.newaxis, :, :] - positions[:, np.newaxis, :]
    tangents = tangent_lengths(ranges, body_radius_m)
    hidden = np.zeros((n, n), dtype=bool)
    rows = np.flatnonzero(candidates.any(axis=1))
    chunk = max(1, OCCLUSION_CHUNK_ELEMENTS // (n * n))
    for start in range(0, len(rows), chunk):
        i = rows[start : start + chunk]
        dots = np.matmul(rel[i], rel[i].transpose(0, 2, 1))  # [., j, k]: d_ij . d_ik
        r = ranges[i]
        r_j, r_k = r[:, :, np.newaxis], r[:, np.newaxis, :]
        # k = j is never nearer; k = i (range 0, its dot 0) never covers.
        covers = (r_k < r_j) & (dots > tangents[i][:, np.newaxis, :] * r_j)
        hidden[i] = candidates[i] & covers.any(axis=2)
    return hidden


def visible_pairs_array(states: FloatArray, camera: CameraConfig) -> Visible:
    """Pairs in range and field of view and not occluded (true bearings), the others counted."""
    n = len(states)
    ranges, azimuths, elevations = true_bearings(states)
    others = ~np.eye(n, dtype=bool)
    in_range = others & (ranges >= camera.range_min_m) & (ranges <= camera.range_max_m)
    in_fov = (np.abs(azimuths) <= math.radians(camera.fov_azimuth_half_deg)) & (
        np.abs(elevations) <= math.radians(camera.fov_elevation_half_deg)
    )
    in_view = in_range & in_fov
    occluded = 0
    if camera.occlusion.enabled:
        radius = camera.occlusion.body_radius_m
        hidden = occluded_array(states[:, 0:3], ranges, in_view, radius)
        occluded = int(np.count_nonzero(hidden))
        in_view &= ~hidden
    observers, detected = np.nonzero(in_view)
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
    return Visible(pairs, outside_fov, int(np.count_nonzero(others & ~in_range)), occluded)


def visible_pairs_python(states: FloatArray, camera: CameraConfig) -> Visible:
    """``visible_pairs_array`` in plain Python: faster for a few UAVs."""
    rows = states.tolist()
    r_min, r_max = camera.range_min_m, camera.range_max_m
    az_half = math.radians(camera.fov_azimuth_half_deg)
    el_half = math.radians(camera.fov_elevation_half_deg)
    occlusion = camera.occlusion.enabled
    radius_2 = camera.occlusion.body_radius_m**2
    pairs: list[Pair] = []
    outside_fov = outside_range = occluded = 0
    hypot, atan2, cos, sin, sqrt = math.hypot, math.atan2, math.cos, math.sin, math.sqrt
    for i, (xi, yi, zi, _v, chi, g) in enumerate(rows):
        cc, sc, cg, sg = cos(chi), sin(chi), cos(g), sin(g)
        first = len(pairs)
        around: list[Around] = []  # every other UAV, for occlusion
        for j, row in enumerate(rows):
            if j == i:
                continue
            dx, dy, dz = row[0] - xi, row[1] - yi, row[2] - zi
            bx = dx * cg * cc + dy * cg * sc - dz * sg
            by = -dx * sc + dy * cc
            bz = dx * sg * cc + dy * sg * sc + dz * cg
            horizontal = hypot(bx, by)
            r = hypot(horizontal, bz)
            if occlusion:
                q = r * r - radius_2
                around.append((r, sqrt(q) if q > 0.0 else 0.0, dx, dy, dz))
            if not r_min <= r <= r_max:
                outside_range += 1
                continue
            az, el = atan2(by, bx), atan2(-bz, horizontal)
            if abs(az) <= az_half and abs(el) <= el_half:
                pairs.append((i, j, r, az, el))
            else:
                outside_fov += 1
        if occlusion and len(pairs) > first:
            nearest_first = sorted(around)
            seen = []
            for pair in pairs[first:]:
                j = pair[1]
                r_j, _t, xj, yj, zj = around[j - 1 if j > i else j]  # around skips i
                for r_k, t_k, xk, yk, zk in nearest_first:  # j is among them: it breaks
                    if r_k >= r_j:  # j itself, or one as far or farther: none nearer covers j
                        seen.append(pair)
                        break
                    if xj * xk + yj * yk + zj * zk > t_k * r_j:  # k covers j
                        break
            occluded += len(pairs) - first - len(seen)
            pairs[first:] = seen
    return Visible(pairs, outside_fov, outside_range, occluded)


def camera_frame(
    states: FloatArray, camera: CameraConfig, rng: np.random.Generator
) -> tuple[list[Detection], FrameCounts]:
    """Detections of one frame of every UAV's camera, observers in index order."""
    geometry = visible_pairs_array if len(states) > NUMPY_ABOVE_UAVS else visible_pairs_python
    pairs, outside_fov, outside_range, occluded = geometry(states, camera)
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
    counts = FrameCounts(
        detected=len(detections),
        outside_fov=outside_fov,
        outside_range=outside_range,
        occluded=occluded,
        dropped=dropped,
    )
    return detections, counts
