"""EKF of the reference neighbour from camera range/azimuth/elevation (paper Section 2.2).

The state is the neighbour's NED position and velocity (and whatever else a
pluggable :class:`ProcessModel` adds); the constant-velocity model of
Eqs. (4)/(6) is provided here, with piecewise-constant white-acceleration process
noise (the acceleration is constant over each prediction, zero-mean, with
standard deviation sigma_a in m/s^2 -- the unit the scenarios give it in); a
constant-acceleration model, which also estimates the neighbour's acceleration,
is in companion/process_models.py.
The filter is filterpy's ``ExtendedKalmanFilter`` rewritten in plain numpy
(:class:`_ExtendedKalmanFilter`), operation for operation in the paths used here
so that every double is the same: a companion runs on small computers, and
``filterpy.kalman`` imports ``scipy.stats`` (about 100 MB and 0.7 s) for a
likelihood this estimator never asks for (issue 11). ``Q`` is filterpy's
``Q_discrete_white_noise`` the same way. This module feeds the filter the
measurement model docs/paper-notes.md fixes (Eqs. 7-9 as printed mix up B and H):

* ``z = (range, azimuth, elevation)`` of ``rel = p_neighbour - p_own`` in the
  observer's body frame, which is its velocity frame (roll 0, pitch gamma,
  yaw chi; axes as in ``mavlink_dialect.setpoint``);
  ``azimuth = atan2(y_b, x_b)``, ``elevation = atan2(-z_b, hypot(x_b, y_b))``;
* residual ``z - h(x_pred)`` with the angles wrapped into (-pi, pi] through
  the filter's ``residual=`` hook (filterpy's); analytic 3 x N Jacobian (zero velocity
  columns); ``R = diag(range_std^2, angle_std^2, angle_std^2)`` from the
  measurement's own standard deviations.

Time: the filter's state has a time. A measurement carries its image time
(the camera's latency is already behind it when it arrives); an update first
predicts to that time with whatever dt it is, so missing frames are simply
longer predictions. A measurement older than the state (a link that delays
with jitter reorders them) is used when it is within ``rerun_window_s``: the
filter goes back to the state it had before the first later measurement,
takes the late one and then the later ones again (exact, at the cost of a
few updates; counted as ``rerun``); an older one is out of sequence, dropped
and counted. :meth:`NeighbourEstimator.predicted` extrapolates to the
controller's time without touching the filter. The observer's position and
attitude passed to an update are those AT THE IMAGE TIME (the caller pairs
them by time); a pose that had to be extrapolated comes with the variance it
adds to the measurement's.

The track's lifecycle: it starts from ``start_detections`` detections
spanning ``start_span_s``, fitted by least squares (``companion/track_start.py``:
a velocity, not zero). An innovation whose NIS ``y^T S^-1 y`` exceeds the gate
is rejected (state and covariance stay as predicted) and counted; only
rejections that persist -- ``max_consecutive_rejections`` in a row spanning
``restart_window_s`` of image time -- restart the track, which meanwhile
goes on predicting (coasting) until the new one has started. Measurements
with non-finite values, non-positive range or standard deviations come from
a peer and are counted and dropped, never raised.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

from companion.track_start import Detection, TrackStart, fit_track_start
from mavlink_dialect.telemetry import wrap_pi

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
FloatArray = npt.NDArray[np.float64]

NIS_GATE_3DOF_999 = 16.266236196238129
"""chi-square quantile, 3 degrees of freedom, 99.9 % (scipy.stats.chi2.ppf(0.999, 3))."""

# Guards of the measurement geometry: a neighbour at the observer or straight
# above it has no azimuth; keep the Jacobian finite (huge) instead of raising.
_MIN_DISTANCE_M = 1e-9

# F and Q are cached per dt rounded to this many seconds; the rounding changes
# a prediction by far less than any measurement noise.
_DT_QUANTUM_S = 1e-9
_MAX_CACHED_DTS = 64

# Time stamps pass through ms and us integers on the wire; a request this
# little before the state's time is rounding, answered with the state itself.
_BACKWARDS_TOLERANCE_S = 1e-6


class ProcessModel(Protocol):
    """A linear process model ``x_k+1 = F(dt) x_k + w``, ``w ~ N(0, Q(dt))``."""

    @property
    def dim(self) -> int:
        """Number of states."""
        ...

    @property
    def position_indices(self) -> tuple[int, int, int]:
        """Indices of the NED position (m) in the state."""
        ...

    @property
    def velocity_indices(self) -> tuple[int, int, int]:
        """Indices of the NED velocity (m/s) in the state."""
        ...

    @property
    def acceleration_indices(self) -> tuple[int, int, int] | None:
        """Indices of the NED acceleration (m/s^2) in the state; None if it has none."""
        ...

    def F(self, dt_s: float) -> FloatArray:
        """State transition over dt (dim x dim)."""
        ...

    def Q(self, dt_s: float) -> FloatArray:
        """Process noise covariance over dt (dim x dim)."""
        ...

    def initial_covariance(
        self, position_cov_m2: FloatArray, velocity_std_m_s: float
    ) -> FloatArray:
        """A new track's covariance: this position block and velocity std, the rest the model's."""
        ...


@dataclass(frozen=True, slots=True)
class ConstantVelocityModel:
    """Constant velocity (Eqs. 4/6) with piecewise-constant white acceleration per axis.

    State ``[x, y, z, vx, vy, vz]``; over a prediction of dt the neighbour's
    acceleration is an unknown constant of standard deviation sigma_a per
    axis, so ``Q = sigma_a^2 G G^T`` with ``G = [dt^2/2 I; dt I]`` (Bar-Shalom's
    discrete white-noise acceleration, filterpy's ``Q_discrete_white_noise``).
    A continuous white-noise model with intensity sigma_a^2 would let the
    velocity random-walk by sigma_a sqrt(dt) every step -- 0.2 m/s per 10 ms
    step for the scenarios' 2 m/s^2 -- and that noise, through the
    differentiators, saturates the followers' inputs.
    """

    accel_noise_std_m_s2: float
    """sigma_a, m/s^2."""

    @property
    def dim(self) -> int:
        """Six states."""
        return 6

    @property
    def position_indices(self) -> tuple[int, int, int]:
        """x, y, z first."""
        return (0, 1, 2)

    @property
    def velocity_indices(self) -> tuple[int, int, int]:
        """vx, vy, vz last."""
        return (3, 4, 5)

    @property
    def acceleration_indices(self) -> None:
        """No acceleration: it is the process noise."""
        return None

    def F(self, dt_s: float) -> FloatArray:
        """``[[I, dt I], [0, I]]``."""
        f = np.eye(6)
        f[0, 3] = f[1, 4] = f[2, 5] = dt_s
        return f

    def Q(self, dt_s: float) -> FloatArray:
        """``sigma_a^2 G G^T``, positions first: filterpy's ``Q_discrete_white_noise(dim=2,
        block_size=3, order_by_dim=False)``, its roundings included (each entry of the 2 x 2
        block, then times the variance)."""
        var = self.accel_noise_std_m_s2**2
        block = np.array([[0.25 * dt_s**4, 0.5 * dt_s**3], [0.5 * dt_s**3, dt_s**2]])
        return np.kron(block, np.eye(3)) * var

    def initial_covariance(
        self, position_cov_m2: FloatArray, velocity_std_m_s: float
    ) -> FloatArray:
        """Block diagonal: position block as given, velocity ``std^2 I``."""
        p = np.zeros((6, 6))
        p[:3, :3] = position_cov_m2
        p[3, 3] = p[4, 4] = p[5, 5] = velocity_std_m_s**2
        return p


@dataclass(frozen=True, slots=True)
class CameraMeasurement:
    """One detection of the neighbour, in the observer's body frame."""

    image_time_s: float
    """When the image was taken, s (the time the measurement describes)."""
    range_m: float
    """Range observer -> neighbour, m."""
    azimuth_rad: float
    """atan2(y_b, x_b), rad, positive to the right."""
    elevation_rad: float
    """atan2(-z_b, hypot(x_b, y_b)), rad, positive up."""
    range_std_m: float
    """1-sigma range noise, m."""
    angle_std_rad: float
    """1-sigma noise of azimuth and of elevation, rad."""


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """Gating, the track's lifecycle and the re-run window of the estimator."""

    nis_gate: float = NIS_GATE_3DOF_999
    """Reject a measurement whose NIS exceeds this (chi-square, 3 dof)."""
    max_consecutive_rejections: int = 10
    """A restart needs at least this many rejections in a row..."""
    restart_window_s: float = 0.0
    """...spanning at least this long in image time: persistent inconsistency, not the
    burst a few mispaired or jittered measurements make (0: the count alone decides)."""
    initial_velocity_std_m_s: float = 10.0
    """1-sigma of each velocity component of a new track's prior (its mean is zero), m/s."""
    start_detections: int = 1
    """Detections a new track is fitted through (``companion/track_start.py``); 1: it
    starts from its first detection at zero velocity, as the paper's filter."""
    start_span_s: float = 0.0
    """...which must span at least this long in image time (more than one detection)."""
    start_window_s: float = 0.5
    """Detections older than this before the newest are not used to start a track."""
    rerun_window_s: float = 0.0
    """A measurement older than the filter's state by at most this is used: the filter
    goes back to the state before it and runs the later measurements again. Older ones
    are dropped as out of sequence (0: every older measurement is)."""

    def __post_init__(self) -> None:
        if not self.nis_gate > 0.0:
            raise ValueError("nis_gate must be positive")
        if self.max_consecutive_rejections < 1:
            raise ValueError("max_consecutive_rejections must be at least 1")
        if not (
            self.initial_velocity_std_m_s > 0.0 and math.isfinite(self.initial_velocity_std_m_s)
        ):
            raise ValueError("initial_velocity_std_m_s must be positive and finite")
        if self.start_detections < 1:
            raise ValueError("start_detections must be at least 1")
        for name in ("restart_window_s", "start_span_s", "start_window_s", "rerun_window_s"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be finite and not negative")
        if self.start_span_s > self.start_window_s:
            raise ValueError("start_span_s must not exceed start_window_s")


class UpdateOutcome(enum.Enum):
    """What an update did with a measurement."""

    INITIALISED = "initialised"
    """Started (or restarted) the track with this measurement."""
    STARTING = "starting"
    """Kept to start a track with (``start_detections`` are not there yet)."""
    ACCEPTED = "accepted"
    """Predicted to the image time and corrected."""
    REJECTED = "rejected"
    """Predicted to the image time; the innovation failed the gate."""
    OUT_OF_SEQUENCE = "out_of_sequence"
    """Older than the filter's state by more than the re-run window: dropped."""
    INVALID = "invalid"
    """Non-finite values or non-positive range or stds: dropped."""


@dataclass(frozen=True, slots=True)
class EstimatorCounters:
    """What happened to the measurements so far."""

    accepted: int
    """Measurements that corrected the state."""
    rejected: int
    """Measurements rejected by the innovation gate."""
    out_of_sequence: int
    """Measurements older than the state by more than the re-run window, dropped."""
    rerun: int
    """Measurements older than the state used by running the later ones again."""
    invalid: int
    """Malformed measurements, dropped."""
    reinitialisations: int
    """Track restarts after persistent rejections (the first start not counted)."""
    consecutive_rejections: int
    """Rejections since the last accepted measurement or (re)start."""


class NeighbourEstimate(NamedTuple):
    """The neighbour's estimated state at one time."""

    time_s: float
    """Time the estimate is for, s."""
    pos_ned_m: Vec3
    """Position, m."""
    vel_ned_m_s: Vec3
    """Velocity, m/s."""
    state: tuple[float, ...]
    """The full state vector of the process model."""
    covariance: FloatArray
    """Its covariance (a copy; dim x dim)."""
    pos_cov_trace_m2: float
    """Trace of the position block, m^2."""
    vel_cov_trace_m2_s2: float
    """Trace of the velocity block, m^2/s^2."""
    accel_ned_m_s2: Vec3 | None = None
    """Acceleration, m/s^2, for a process model that has one (None for constant velocity)."""


def _body(rel: Vec3, chi_rad: float, gamma_rad: float) -> tuple[Vec3, Mat3]:
    """``rel`` in the velocity frame, and that frame's axes (x_v, y_v, z_v) in NED."""
    cc, sc = math.cos(chi_rad), math.sin(chi_rad)
    cg, sg = math.cos(gamma_rad), math.sin(gamma_rad)
    x_v = (cg * cc, cg * sc, -sg)
    y_v = (-sc, cc, 0.0)
    z_v = (sg * cc, sg * sc, cg)
    rx, ry, rz = rel
    body = (
        x_v[0] * rx + x_v[1] * ry + x_v[2] * rz,
        y_v[0] * rx + y_v[1] * ry,
        z_v[0] * rx + z_v[1] * ry + z_v[2] * rz,
    )
    return body, (x_v, y_v, z_v)


def _measure(rel: Vec3, chi_rad: float, gamma_rad: float) -> tuple[Vec3, Mat3]:
    """z of ``rel`` and dz/d(rel) (3 x 3), in one pass."""
    (xb, yb, zb), (x_v, y_v, z_v) = _body(rel, chi_rad, gamma_rad)
    horizontal = math.hypot(xb, yb)
    z = (math.hypot(horizontal, zb), math.atan2(yb, xb), math.atan2(-zb, horizontal))
    horizontal = max(horizontal, _MIN_DISTANCE_M)
    distance = max(z[0], _MIN_DISTANCE_M)
    # Gradients in the body frame, rotated to NED by the rows of the axes:
    # d/drel = sum_k d/db_k * axis_k.
    inv_r = 1.0 / distance
    az_x, az_y = -yb / horizontal**2, xb / horizontal**2
    el_common = zb / (horizontal * distance**2)
    el_x, el_y, el_z = xb * el_common, yb * el_common, -horizontal / distance**2
    jacobian = (
        (rel[0] * inv_r, rel[1] * inv_r, rel[2] * inv_r),
        (
            az_x * x_v[0] + az_y * y_v[0],
            az_x * x_v[1] + az_y * y_v[1],
            az_x * x_v[2],
        ),
        (
            el_x * x_v[0] + el_y * y_v[0] + el_z * z_v[0],
            el_x * x_v[1] + el_y * y_v[1] + el_z * z_v[1],
            el_x * x_v[2] + el_z * z_v[2],
        ),
    )
    return z, jacobian


def measurement(
    target_pos_ned_m: Vec3, observer_pos_ned_m: Vec3, chi_rad: float, gamma_rad: float
) -> Vec3:
    """``(range_m, azimuth_rad, elevation_rad)`` of a target seen by an observer."""
    return _measure(_relative(target_pos_ned_m, observer_pos_ned_m), chi_rad, gamma_rad)[0]


def measurement_jacobian(
    target_pos_ned_m: Vec3, observer_pos_ned_m: Vec3, chi_rad: float, gamma_rad: float
) -> Mat3:
    """d(range, azimuth, elevation) / d(target position), rows per measurement."""
    return _measure(_relative(target_pos_ned_m, observer_pos_ned_m), chi_rad, gamma_rad)[1]


def _relative(target: Vec3, observer: Vec3) -> Vec3:
    return (target[0] - observer[0], target[1] - observer[1], target[2] - observer[2])


def inverse_measurement(
    range_m: float,
    azimuth_rad: float,
    elevation_rad: float,
    observer_pos_ned_m: Vec3,
    chi_rad: float,
    gamma_rad: float,
) -> tuple[Vec3, Mat3]:
    """The target position a measurement implies, and d(position)/d(range, az, el)."""
    ca, sa = math.cos(azimuth_rad), math.sin(azimuth_rad)
    ce, se = math.cos(elevation_rad), math.sin(elevation_rad)
    _, (x_v, y_v, z_v) = _body((0.0, 0.0, 0.0), chi_rad, gamma_rad)
    # Body-frame direction and its derivatives, each mapped to NED by the axes.
    d_range = (ce * ca, ce * sa, -se)
    d_az = (-range_m * ce * sa, range_m * ce * ca, 0.0)
    d_el = (-range_m * se * ca, -range_m * se * sa, -range_m * ce)
    columns = tuple(
        tuple(b[0] * x_v[i] + b[1] * y_v[i] + b[2] * z_v[i] for i in range(3))
        for b in (d_range, d_az, d_el)
    )
    pos = (
        observer_pos_ned_m[0] + range_m * columns[0][0],
        observer_pos_ned_m[1] + range_m * columns[0][1],
        observer_pos_ned_m[2] + range_m * columns[0][2],
    )
    jacobian = (
        (columns[0][0], columns[1][0], columns[2][0]),
        (columns[0][1], columns[1][1], columns[2][1]),
        (columns[0][2], columns[1][2], columns[2][2]),
    )
    return pos, jacobian


def _wrapped_residual(z: FloatArray, hx: FloatArray) -> FloatArray:
    """``z - hx`` with the azimuth residual wrapped into (-pi, pi].

    Elevations lie in [-pi/2, pi/2], so their difference needs no wrapping.
    """
    y = z - hx
    azimuth = float(y[1, 0])
    if not -math.pi < azimuth <= math.pi:
        y[1, 0] = wrap_pi(azimuth)
    return y


def inverse_3x3(m: FloatArray) -> FloatArray:
    """Closed-form inverse of a 3 x 3 matrix (the innovation covariance is symmetric
    positive definite here, so it always exists)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    co_a, co_b, co_c = e * i - f * h, f * g - d * i, d * h - e * g
    r = 1.0 / (a * co_a + b * co_b + c * co_c)
    return np.array(
        [
            [co_a * r, (c * h - b * i) * r, (b * f - c * e) * r],
            [co_b * r, (a * i - c * g) * r, (c * d - a * f) * r],
            [co_c * r, (b * g - a * h) * r, (a * e - b * d) * r],
        ]
    )


class _ExtendedKalmanFilter:
    """filterpy's ``ExtendedKalmanFilter`` as this estimator uses it, in plain numpy.

    The same attributes and the same operations in the same order (filterpy 2.0.0,
    kalman/EKF.py), so the doubles are filterpy's: ``predict`` is filterpy's with its
    ``predict_x`` overridden to drop ``dot(B, u)`` of the unused control input (the
    documented extension point; ``B u`` is zero); ``update`` is filterpy's (the Joseph
    form, the same attributes left behind) but inverts the 3 x 3 innovation covariance
    in closed form and copies ``z`` instead of deep-copying it: ``scipy.linalg.inv`` of
    a 3 x 3 costs 5.8 us here, the closed form 2 us, in an update of about 15 us that
    runs for every camera frame of every UAV. Left out: the control input, the
    likelihood and Mahalanobis properties (filterpy computes them with ``scipy.stats``)
    and ``predict_update``. tests/test_estimator.py checks it against filterpy.

    Products are ``ndarray.dot`` calls: the BLAS calls of ``@`` (and of filterpy's
    ``np.dot``) at half the cost of ``@``'s dispatch for arrays this small (0.35 us
    against 0.7 us; tests/test_speed_ekf.py checks they give the same bits).
    """

    def __init__(self, dim_x: int, dim_z: int) -> None:
        self.dim_x = dim_x
        self.dim_z = dim_z
        self.x: FloatArray = np.zeros((dim_x, 1))
        self.P: FloatArray = np.eye(dim_x)
        self.F: FloatArray = np.eye(dim_x)
        self.R: FloatArray = np.eye(dim_z)
        self.Q: FloatArray = np.eye(dim_x)
        self.y: FloatArray = np.zeros((dim_z, 1))
        self.z: FloatArray = np.full((dim_z, 1), np.nan)
        self.K: FloatArray = np.zeros((dim_x, 1))
        self.S: FloatArray = np.zeros((dim_z, dim_z))
        self.SI: FloatArray = np.zeros((dim_z, dim_z))
        self._I: FloatArray = np.eye(dim_x)
        self.x_prior: FloatArray = self.x.copy()
        self.P_prior: FloatArray = self.P.copy()
        self.x_post: FloatArray = self.x.copy()
        self.P_post: FloatArray = self.P.copy()

    def predict_x(self) -> None:
        """filterpy's, without the control input."""
        self.x = self.F.dot(self.x)

    def predict(self) -> None:
        """filterpy's ``predict``: ``P = dot(F, P).dot(F.T) + Q``.
        The priors are copies, as filterpy's (``ndarray.copy``, the same values as its
        ``np.copy`` at half the cost)."""
        self.predict_x()
        self.P = self.F.dot(self.P).dot(self.F.T) + self.Q
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()

    def update(
        self,
        z: FloatArray,
        HJacobian: Callable[..., FloatArray],
        Hx: Callable[..., FloatArray],
        R: FloatArray | None = None,
        args: tuple[object, ...] = (),
        hx_args: tuple[object, ...] = (),
        residual: Callable[[FloatArray, FloatArray], FloatArray] = np.subtract,
    ) -> None:
        H = HJacobian(self.x, *args)
        hx = Hx(self.x, *hx_args)
        self.update_linearised(z, H, self.R if R is None else R, hx, residual)

    def update_linearised(
        self,
        z: FloatArray,
        H: FloatArray,
        R: FloatArray,
        hx: FloatArray,
        residual: Callable[[FloatArray, FloatArray], FloatArray],
    ) -> None:
        """``update`` with the Jacobian and ``h(x)`` at the state given: the same
        operations, without the calls that make them."""
        P = self.P
        PHT = P.dot(H.T)
        self.S = S = H.dot(PHT) + R
        self.SI = SI = inverse_3x3(S) if self.dim_z == 3 else np.asarray(np.linalg.inv(S))
        self.K = K = PHT.dot(SI)
        self.y = y = residual(z, hx)
        self.x = x = self.x + K.dot(y)
        I_KH = self._I - K.dot(H)
        self.P = P = I_KH.dot(P).dot(I_KH.T) + K.dot(R).dot(K.T)
        self.z = z.copy()
        self.x_post = x.copy()
        self.P_post = P.copy()


def _quadratic_form(y: list[float], m: list[list[float]]) -> float:
    """``y^T M y`` for a 3-vector, in plain floats (cheaper than numpy at this size)."""
    y0, y1, y2 = y
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
    return (
        y0 * (m00 * y0 + m01 * y1 + m02 * y2)
        + y1 * (m10 * y0 + m11 * y1 + m12 * y2)
        + y2 * (m20 * y0 + m21 * y1 + m22 * y2)
    )


def _valid(m: CameraMeasurement) -> bool:
    isfinite = math.isfinite
    return (
        isfinite(m.image_time_s)
        and isfinite(m.azimuth_rad)
        and isfinite(m.elevation_rad)
        and 0.0 < m.range_m < math.inf
        and 0.0 < m.range_std_m < math.inf
        and 0.0 < m.angle_std_rad < math.inf
    )


@dataclass(frozen=True, slots=True)
class _Used:
    """A measurement the filter took, and the filter as it was just before: what a
    measurement older than it needs to run again from there."""

    m: CameraMeasurement
    observer: tuple[Vec3, float, float]
    """Position, chi, gamma at the image time."""
    pose_variance: Vec3
    time_s: float
    x: FloatArray
    P: FloatArray
    consecutive_rejections: int
    rejecting_since_s: float | None


class NeighbourEstimator:
    """Tracks one neighbour; time is always an argument."""

    def __init__(self, model: ProcessModel, params: EstimatorParams | None = None) -> None:
        self._model = model
        self._params = EstimatorParams() if params is None else params
        dim = model.dim
        self._pos_idx = model.position_indices
        self._vel_idx = model.velocity_indices
        self._acc_idx = model.acceleration_indices
        self._ekf = _ExtendedKalmanFilter(dim_x=dim, dim_z=3)
        # Reused every update: the filter copies z and only reads H, hx and R.
        self._H = np.zeros((3, dim))
        self._hx = np.zeros((3, 1))
        self._z = np.zeros((3, 1))
        self._ekf.R = np.zeros((3, 3))
        self._cache: dict[int, tuple[FloatArray, FloatArray]] = {}
        self._time_s: float | None = None
        self._restart_pending = False
        self._starting: list[Detection] = []
        """Detections a new track will be fitted through."""
        self._used: deque[_Used] = deque()
        """What the filter took within the re-run window, oldest first."""
        self._last_nis = math.nan
        self._accepted = 0
        self._rejected = 0
        self._out_of_sequence = 0
        self._rerun = 0
        self._invalid = 0
        self._reinitialisations = 0
        self._consecutive_rejections = 0
        self._rejecting_since_s: float | None = None

    @property
    def model(self) -> ProcessModel:
        """The process model."""
        return self._model

    @property
    def initialised(self) -> bool:
        """Whether a track exists (it has started)."""
        return self._time_s is not None

    @property
    def time_s(self) -> float | None:
        """Time of the filter's state, s; None before the track starts."""
        return self._time_s

    @property
    def last_nis(self) -> float:
        """NIS of the last gated update (accepted or rejected); NaN before the first."""
        return self._last_nis

    @property
    def rejected(self) -> int:
        """Measurements rejected by the gate so far (cheaper than ``counters``)."""
        return self._rejected

    @property
    def counters(self) -> EstimatorCounters:
        """Counts of what happened to the measurements."""
        return EstimatorCounters(
            accepted=self._accepted,
            rejected=self._rejected,
            out_of_sequence=self._out_of_sequence,
            rerun=self._rerun,
            invalid=self._invalid,
            reinitialisations=self._reinitialisations,
            consecutive_rejections=self._consecutive_rejections,
        )

    def estimate(self) -> NeighbourEstimate | None:
        """The state at the filter's own time; None before the track starts."""
        if self._time_s is None:
            return None
        return self._estimate(self._time_s, self._ekf.x, self._ekf.P.copy())

    def predicted(self, time_s: float) -> NeighbourEstimate | None:
        """The state extrapolated to ``time_s`` (>= the filter's time); the filter is unchanged."""
        if self._time_s is None:
            return None
        dt = time_s - self._time_s
        if dt < -_BACKWARDS_TOLERANCE_S:
            raise ValueError(f"cannot predict back from {self._time_s} s to {time_s} s")
        if dt <= 0.0:
            return self._estimate(time_s, self._ekf.x, self._ekf.P.copy())
        f, q = self._transition(dt)
        return self._estimate(time_s, f.dot(self._ekf.x), f.dot(self._ekf.P).dot(f.T) + q)

    def update(
        self,
        m: CameraMeasurement,
        observer_pos_ned_m: Vec3,
        observer_chi_rad: float,
        observer_gamma_rad: float,
        pose_variance: Vec3 = (0.0, 0.0, 0.0),
    ) -> UpdateOutcome:
        """Use one measurement; the observer's pose is the one at ``m.image_time_s``.
        ``pose_variance``: what the pose's own uncertainty adds to the measurement's
        variances (range m^2, azimuth and elevation rad^2), for a pose extrapolated
        rather than interpolated."""
        isfinite = math.isfinite
        ox, oy, oz = observer_pos_ned_m
        if not (
            _valid(m)
            and isfinite(ox)
            and isfinite(oy)
            and isfinite(oz)
            and isfinite(observer_chi_rad)
            and isfinite(observer_gamma_rad)
            and all(isfinite(v) and v >= 0.0 for v in pose_variance)
        ):
            self._invalid += 1
            return UpdateOutcome.INVALID
        observer = (observer_pos_ned_m, observer_chi_rad, observer_gamma_rad)
        if self._time_s is not None and m.image_time_s < self._time_s:
            if not self._restart_pending:
                return self._rerun_from(m, observer, pose_variance)
            if m.image_time_s < self._time_s - self._params.rerun_window_s:
                self._out_of_sequence += 1
                return UpdateOutcome.OUT_OF_SEQUENCE
        return self._apply(m, observer, pose_variance, counted=True)

    def _apply(
        self,
        m: CameraMeasurement,
        observer: tuple[Vec3, float, float],
        pose_variance: Vec3,
        counted: bool,
    ) -> UpdateOutcome:
        """Start the track with ``m`` or update it (``counted``: the first time ``m`` is
        seen, not a run again)."""
        if self._time_s is None or self._restart_pending:
            return self._start_with(m, observer, pose_variance)
        ekf = self._ekf
        if self._params.rerun_window_s > 0.0:
            self._used.append(
                _Used(
                    m,
                    observer,
                    pose_variance,
                    self._time_s,
                    ekf.x,
                    ekf.P,
                    self._consecutive_rejections,
                    self._rejecting_since_s,
                )
            )
        dt = m.image_time_s - self._time_s
        if dt > 0.0:
            ekf.F, ekf.Q = self._transition(dt)
            ekf.predict()
            self._time_s = m.image_time_s
        x_pred, p_pred = ekf.x, ekf.P

        (ox, oy, oz), observer_chi_rad, observer_gamma_rad = observer
        px, py, pz = self._pos_idx
        state = x_pred[:, 0].tolist()
        rel = (state[px] - ox, state[py] - oy, state[pz] - oz)
        h, jac = _measure(rel, observer_chi_rad, observer_gamma_rad)
        H, hx, z, R = self._H, self._hx, self._z, ekf.R
        for row in range(3):
            hx[row, 0] = h[row]
            H[row, px], H[row, py], H[row, pz] = jac[row]
        z[0, 0], z[1, 0], z[2, 0] = m.range_m, m.azimuth_rad, m.elevation_rad
        angle_var = m.angle_std_rad**2
        R[0, 0] = m.range_std_m**2 + pose_variance[0]
        R[1, 1] = angle_var + pose_variance[1]
        R[2, 2] = angle_var + pose_variance[2]
        ekf.update_linearised(z, H, R, hx, _wrapped_residual)

        nis = _quadratic_form(ekf.y[:, 0].tolist(), ekf.SI.tolist())
        self._last_nis = nis
        if not nis <= self._params.nis_gate:  # a NaN NIS fails the gate too
            # update assigns new arrays, so the predicted ones are intact.
            ekf.x, ekf.P = x_pred, p_pred
            self._rejected += counted
            self._consecutive_rejections += 1
            if self._rejecting_since_s is None:
                self._rejecting_since_s = m.image_time_s
            params = self._params
            if (
                self._consecutive_rejections >= params.max_consecutive_rejections
                and m.image_time_s - self._rejecting_since_s >= params.restart_window_s
            ):
                self._restart_pending = True
                self._starting = []
            return UpdateOutcome.REJECTED
        self._accepted += counted
        self._consecutive_rejections = 0
        self._rejecting_since_s = None
        return UpdateOutcome.ACCEPTED

    def _rerun_from(
        self, m: CameraMeasurement, observer: tuple[Vec3, float, float], pose_variance: Vec3
    ) -> UpdateOutcome:
        """``m`` is older than the state: go back to the filter as it was before the first
        measurement later than ``m``, take ``m``, and take the later ones again."""
        assert self._time_s is not None
        used = self._used
        window = self._params.rerun_window_s
        while used and used[0].m.image_time_s < self._time_s - window:
            used.popleft()
        later = next((i for i, u in enumerate(used) if u.m.image_time_s > m.image_time_s), None)
        if later is None or used[later].time_s > m.image_time_s:
            self._out_of_sequence += 1
            return UpdateOutcome.OUT_OF_SEQUENCE
        again = [used.pop() for _ in range(len(used) - later)][::-1]
        first = again[0]
        self._time_s = first.time_s
        self._ekf.x, self._ekf.P = first.x, first.P
        self._consecutive_rejections = first.consecutive_rejections
        self._rejecting_since_s = first.rejecting_since_s
        self._rerun += 1
        outcome = self._apply(m, observer, pose_variance, counted=True)
        last_nis = self._last_nis
        for u in again:
            self._apply(u.m, u.observer, u.pose_variance, counted=False)
        self._last_nis = last_nis
        return outcome

    def _transition(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        key = round(dt_s / _DT_QUANTUM_S)
        cached = self._cache.get(key)
        if cached is None:
            if len(self._cache) >= _MAX_CACHED_DTS:
                self._cache.clear()
            dt_q = key * _DT_QUANTUM_S
            cached = (self._model.F(dt_q), self._model.Q(dt_q))
            self._cache[key] = cached
        return cached

    def _start_with(
        self, m: CameraMeasurement, observer: tuple[Vec3, float, float], pose_variance: Vec3
    ) -> UpdateOutcome:
        """Keep ``m`` for the new track; start it once the detections suffice."""
        observer_pos_ned_m, chi_rad, gamma_rad = observer
        pos, jac = inverse_measurement(
            m.range_m, m.azimuth_rad, m.elevation_rad, observer_pos_ned_m, chi_rad, gamma_rad
        )
        j = np.array(jac)
        angle_var = m.angle_std_rad**2
        r = np.diag(
            [
                m.range_std_m**2 + pose_variance[0],
                angle_var + pose_variance[1],
                angle_var + pose_variance[2],
            ]
        )
        params = self._params
        starting = self._starting
        pos_cov = j @ r @ j.T
        starting.append(Detection(m.image_time_s, pos, pos_cov))
        newest = max(d.image_time_s for d in starting)
        starting[:] = [d for d in starting if d.image_time_s >= newest - params.start_window_s]
        span = newest - min(d.image_time_s for d in starting)
        # image times come in microseconds: a span a rounding short of the bound is there
        if params.start_detections > 1 and (
            len(starting) < params.start_detections or span < params.start_span_s - 1e-7
        ):
            return UpdateOutcome.STARTING
        if params.start_detections == 1:
            start = TrackStart(
                m.image_time_s,
                pos,
                (0.0, 0.0, 0.0),
                _pos_vel_covariance(pos_cov, params.initial_velocity_std_m_s),
            )
        else:
            start = fit_track_start(starting, params.initial_velocity_std_m_s)
        self._initialise(start)
        return UpdateOutcome.INITIALISED

    def _initialise(self, start: TrackStart) -> None:
        if self._restart_pending:
            self._reinitialisations += 1
        x = np.zeros((self._model.dim, 1))
        p = self._model.initial_covariance(
            start.covariance[:3, :3], self._params.initial_velocity_std_m_s
        )
        indices = (*self._pos_idx, *self._vel_idx)
        for i, value in zip(indices, (*start.pos_ned_m, *start.vel_ned_m_s), strict=True):
            x[i, 0] = value
        for a, ia in enumerate(indices):
            for b, ib in enumerate(indices):
                p[ia, ib] = start.covariance[a, b]
        self._ekf.x = x
        self._ekf.P = p
        self._time_s = start.time_s
        self._restart_pending = False
        self._starting = []
        self._used.clear()
        self._consecutive_rejections = 0
        self._rejecting_since_s = None

    def _estimate(self, time_s: float, x: FloatArray, p: FloatArray) -> NeighbourEstimate:
        """Package a state and a covariance the caller owns (it is not copied)."""
        px, py, pz = self._pos_idx
        vx, vy, vz = self._vel_idx
        state = x[:, 0].tolist()
        variances = p.diagonal().tolist()
        acc = self._acc_idx
        return NeighbourEstimate(
            time_s=time_s,
            pos_ned_m=(state[px], state[py], state[pz]),
            vel_ned_m_s=(state[vx], state[vy], state[vz]),
            state=tuple(state),
            covariance=p,
            pos_cov_trace_m2=variances[px] + variances[py] + variances[pz],
            vel_cov_trace_m2_s2=variances[vx] + variances[vy] + variances[vz],
            accel_ned_m_s2=None if acc is None else (state[acc[0]], state[acc[1]], state[acc[2]]),
        )


def _pos_vel_covariance(position_cov_m2: FloatArray, velocity_std_m_s: float) -> FloatArray:
    """Position block as given, velocity ``std^2 I``, no cross terms (6 x 6)."""
    p = np.zeros((6, 6))
    p[:3, :3] = position_cov_m2
    p[3, 3] = p[4, 4] = p[5, 5] = velocity_std_m_s**2
    return p
