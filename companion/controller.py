"""Two-layer sliding-mode formation controller (paper Section 3, as docs/paper-notes.md fixes it).

Outer loop, Eq. (33): with ``e = p_own - p_ref`` and ``p_ref = p_neighbour +
offset`` (NED), the virtual input is ``u = v_ref - a tanh(rho e)`` per axis --
the velocity the UAV should fly.

Inner references (docs/paper-notes.md; Eq. 34's ``v_d = -u3 / sin(gamma_d)`` is singular
in level flight): ``v_d = |u|``, ``chi_d = atan2(u2, u1)``,
``gamma_d = -atan2(u3, hypot(u1, u2))`` (z is down, gamma positive climbing).
Where u has no direction (``|u|`` or its horizontal part ~0) the previous
chi_d / gamma_d is held; before any direction was seen, the UAV's own angles
are used, so the surface starts at zero rather than at an arbitrary angle.
Their time derivatives come from three Eq. (11) differentiators, chi_d's in
angle mode -- or, with the acceleration feed-forward, from the chain rule.

Acceleration feed-forward (``Feedforward.ACCELERATION``, issue 12): the
reference's acceleration enters the inner references' derivatives, not the
outer loop's reference. Differentiating Eq. (33),
``u_dot = a_ref - a rho sech^2(rho e) (v_own - v_ref)`` per axis (``e_dot =
v_own - v_ref``, the own velocity from the own state), and
``(v_d, chi_d, gamma_d)_dot`` follow from u_dot through the Jacobian of the
map above (:func:`reference_rates`). This replaces the differentiators: they
see v_ref inside u, so their output already holds a_ref (late and noisy);
adding a_ref on top of them would count it twice. The chain rule has neither
the differentiators' lag nor their gain of up to ``sqrt(2) R`` on the noise of
the estimated v_ref; what it costs is the estimated acceleration's own noise.
u itself stays Eq. (33): with the exact derivative fed forward the inner loop
tracks u without a steady lag, so a velocity lead ``v_ref + T a_ref`` in the
outer loop would only add noise.

Inner loop, Eqs. (35)-(38), with the index convention of Eqs. (36)-(38)
(Eq. 43 pairs k2 with s_chi instead; the input equations win): index 1 with
s_v (a_x), index 2 with s_gamma (a_y, rho5), index 3 with s_chi (a_z, rho6).
``V = max(v, v_min)`` is the UAV's own guarded speed, not the paper's v_d: the
plant divides by the same V in Eq. (1), so V cancels and, while no axis
saturates, ``s_dot = -k s - tau sgn(s) - b tanh(rho s)`` up to the
differentiators' error (Eq. 43). Each axis is then clipped to its bound,
Eq. (2). ``sgn`` is the paper's sign(), or ``clip(s / phi, -1, 1)`` with a
boundary layer phi.

Leader mode (:func:`step_leader`) is the same controller with the desired
path and its exact derivative as the reference; :func:`level_flight_accel` is
the fallback while there is no reference to track.

Everything here is plain-Python float arithmetic: it runs every step for
every UAV.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

from companion.differentiator import (
    DifferentiatorForm,
    DifferentiatorParams,
    SecondOrderDifferentiator,
)
from companion.trajectory import DesiredPath, PathPoint
from mavlink_dialect.telemetry import wrap_pi

Vec3 = tuple[float, float, float]
Flags3 = tuple[bool, bool, bool]

# Below this speed (m/s) a vector has no usable direction.
_NO_DIRECTION_M_S = 1e-9


class Feedforward(enum.Enum):
    """Where the inner references' derivatives come from."""

    NONE = "none"
    """The Eq. (11) differentiators (the paper)."""
    ACCELERATION = "acceleration"
    """The chain rule through Eq. (33) with the reference's acceleration."""


@dataclass(frozen=True, slots=True)
class ControllerGains:
    """Gains, limits and timing of the controller.

    Per-axis triples follow the paper's indices: outer ones are (north, east,
    down); inner ones are (speed / a_x, flight-path angle / a_y, course / a_z).
    """

    a_m_s: Vec3
    """Outer-loop speed authority a1..a3 of Eq. (33), m/s."""
    rho_per_m: Vec3
    """Outer-loop slopes rho1..rho3 of Eq. (33), 1/m."""
    k_per_s: Vec3
    """Linear inner gains k1..k3 of Eqs. (36)-(38), 1/s."""
    tau: Vec3
    """Switching gains tau1..tau3: m/s^2 for speed, rad/s for the angles."""
    b: Vec3
    """tanh gains b1..b3: m/s^2 for speed, rad/s for the angles."""
    rho_inner: Vec3
    """tanh slopes rho4..rho6: s/m for speed, 1/rad for the angles."""
    a_max_m_s2: Vec3
    """Input bounds (a_x, a_y, a_z) of Eq. (2), m/s^2."""
    v_min_m_s: float
    """Speed guard: V = max(v, v_min) in Eqs. (37)-(38), m/s."""
    dt_s: float
    """Control step, s (the differentiators are discretised for it)."""
    differentiator_r_per_s: float = 20.0
    """R of the Eq. (11) differentiators, 1/s."""
    differentiator_form: DifferentiatorForm = DifferentiatorForm.PAPER
    """Paper or critically damped differentiator."""
    differentiator_initialise_on_first_input: bool = False
    """False: differentiators start at zero as the paper says."""
    boundary_layer: Vec3 | None = None
    """None: the paper's sign(); else widths phi for (s_v m/s, s_gamma rad, s_chi rad)."""
    feedforward: Feedforward = Feedforward.NONE
    """Differentiators (the paper) or the reference's acceleration, chain-ruled."""
    command_filter_lead: float | None = None
    """None: the surfaces are against the raw inner references (the paper); else against
    each differentiator's ``x1 + lead * lag * x2`` (the command filter, issue 12)."""
    command_filter_rate_limit: float | None = None
    """With the command filter: None, or eta in (0, 1]: each differentiator (x1's steps and
    x2) held to the rate ``eta a_max_x`` (speed), ``eta a_max_y / V`` or ``eta a_max_z / V``
    (angles)."""

    def __post_init__(self) -> None:
        for name in ("a_m_s", "rho_per_m", "k_per_s", "tau", "b", "rho_inner"):
            if any(not (g >= 0.0 and math.isfinite(g)) for g in getattr(self, name)):
                raise ValueError(f"{name} must be finite and non-negative")
        if any(not (a > 0.0 and math.isfinite(a)) for a in self.a_max_m_s2):
            raise ValueError("a_max_m_s2 must be positive and finite")
        if not (self.v_min_m_s > 0.0 and math.isfinite(self.v_min_m_s)):
            raise ValueError("v_min_m_s must be positive and finite")
        if self.boundary_layer is not None and any(
            not (phi > 0.0 and math.isfinite(phi)) for phi in self.boundary_layer
        ):
            raise ValueError("boundary_layer widths must be positive and finite")
        lead, eta = self.command_filter_lead, self.command_filter_rate_limit
        if lead is not None and not (0.0 <= lead <= 2.0):
            raise ValueError("command_filter_lead must be in [0, 2]")
        if eta is not None and (lead is None or not (0.0 < eta <= 1.0)):
            raise ValueError("command_filter_rate_limit must be in (0, 1], with a lead")
        if lead is not None and self.feedforward is Feedforward.ACCELERATION:
            raise ValueError("the command filter filters the differentiators: not with feedforward")
        if lead is not None and not self.differentiator_initialise_on_first_input:
            raise ValueError(
                "the command filter's x1 is the reference: start it on its first input"
            )

    def differentiator_params(self) -> DifferentiatorParams:
        """The differentiators' parameters."""
        return DifferentiatorParams(
            r_per_s=self.differentiator_r_per_s,
            dt_s=self.dt_s,
            form=self.differentiator_form,
            initialise_on_first_input=self.differentiator_initialise_on_first_input,
        )


class AccelCommand(NamedTuple):
    """Velocity-frame inputs before and after the Eq. (2) bounds."""

    accel_unsaturated_m_s2: Vec3
    """(a_x, a_y, a_z) as the control law asks, m/s^2."""
    accel_cmd_m_s2: Vec3
    """(a_x, a_y, a_z) clipped to the bounds, m/s^2."""
    saturated: Flags3
    """Which axes were clipped."""


class ControlOutput(NamedTuple):
    """Everything one controller step computed."""

    pos_error_ned_m: Vec3
    """e = p_own - (p_ref + offset), m."""
    u_ned_m_s: Vec3
    """Virtual input u of Eq. (33), m/s."""
    v_d_m_s: float
    """Inner reference speed |u|, m/s."""
    chi_d_rad: float
    """Inner reference course, rad, (-pi, pi]."""
    gamma_d_rad: float
    """Inner reference flight-path angle, rad, positive climbing."""
    v_d_dot_m_s2: float
    """Estimate of dv_d/dt (differentiator or feed-forward), m/s^2."""
    chi_d_dot_rad_s: float
    """Estimate of dchi_d/dt (differentiator or feed-forward), rad/s."""
    gamma_d_dot_rad_s: float
    """Estimate of dgamma_d/dt (differentiator or feed-forward), rad/s."""
    s_v_m_s: float
    """Sliding surface v - v_d, m/s."""
    s_chi_rad: float
    """Sliding surface wrap(chi - chi_d), rad."""
    s_gamma_rad: float
    """Sliding surface gamma - gamma_d, rad."""
    accel_unsaturated_m_s2: Vec3
    """(a_x, a_y, a_z) of Eqs. (36)-(38) before the bounds, m/s^2."""
    accel_cmd_m_s2: Vec3
    """(a_x, a_y, a_z) clipped to Eq. (2), m/s^2: the command."""
    saturated: Flags3
    """Which axes were clipped."""


def outer_loop_u(
    own_pos_ned_m: Vec3,
    ref_pos_ned_m: Vec3,
    ref_vel_ned_m_s: Vec3,
    offset_ned_m: Vec3,
    a_m_s: Vec3,
    rho_per_m: Vec3,
) -> tuple[Vec3, Vec3]:
    """Eq. (33): ``(e, u)`` with ``e = p_own - p_ref - offset``, ``u = v_ref - a tanh(rho e)``."""
    px, py, pz = own_pos_ned_m
    rx, ry, rz = ref_pos_ned_m
    ox, oy, oz = offset_ned_m
    ex, ey, ez = px - rx - ox, py - ry - oy, pz - rz - oz
    vx, vy, vz = ref_vel_ned_m_s
    a1, a2, a3 = a_m_s
    r1, r2, r3 = rho_per_m
    tanh = math.tanh
    return (ex, ey, ez), (vx - a1 * tanh(r1 * ex), vy - a2 * tanh(r2 * ey), vz - a3 * tanh(r3 * ez))


def inner_references(
    u_ned_m_s: Vec3, held_chi_rad: float, held_gamma_rad: float
) -> tuple[float, float, float]:
    """``(v_d, chi_d, gamma_d)`` of the velocity u; held angles where u has no direction."""
    u1, u2, u3 = u_ned_m_s
    horizontal = math.hypot(u1, u2)
    v_d = math.hypot(horizontal, u3)
    chi_d = math.atan2(u2, u1) if horizontal > _NO_DIRECTION_M_S else held_chi_rad
    gamma_d = -math.atan2(u3, horizontal) if v_d > _NO_DIRECTION_M_S else held_gamma_rad
    return v_d, chi_d, gamma_d


def outer_loop_u_dot(
    error_ned_m: Vec3,
    own_vel_ned_m_s: Vec3,
    ref_vel_ned_m_s: Vec3,
    ref_accel_ned_m_s2: Vec3,
    a_m_s: Vec3,
    rho_per_m: Vec3,
) -> Vec3:
    """The time derivative of Eq. (33)'s u:
    ``a_ref - a rho (1 - tanh^2(rho e)) (v_own - v_ref)`` per axis, m/s^2."""
    tanh = math.tanh
    out = []
    for e, v, vr, ar, a, rho in zip(
        error_ned_m,
        own_vel_ned_m_s,
        ref_vel_ned_m_s,
        ref_accel_ned_m_s2,
        a_m_s,
        rho_per_m,
        strict=True,
    ):
        t = tanh(rho * e)
        out.append(ar - a * rho * (1.0 - t * t) * (v - vr))
    return out[0], out[1], out[2]


def reference_rates(u_ned_m_s: Vec3, u_dot_ned_m_s2: Vec3) -> tuple[float, float, float]:
    """``(v_d_dot, chi_d_dot, gamma_d_dot)`` of :func:`inner_references` for a u moving
    at u_dot: ``u . u_dot / |u|``, ``(u1 u2_dot - u2 u1_dot) / h^2`` and
    ``-(h u3_dot - u3 h_dot) / |u|^2`` with ``h = hypot(u1, u2)``; 0 for an angle held
    where u has no direction."""
    u1, u2, u3 = u_ned_m_s
    d1, d2, d3 = u_dot_ned_m_s2
    h = math.hypot(u1, u2)
    v = math.hypot(h, u3)
    if v <= _NO_DIRECTION_M_S:
        return 0.0, 0.0, 0.0
    v_dot = (u1 * d1 + u2 * d2 + u3 * d3) / v
    if h <= _NO_DIRECTION_M_S:
        return v_dot, 0.0, 0.0
    h_dot = (u1 * d1 + u2 * d2) / h
    return v_dot, (u1 * d2 - u2 * d1) / (h * h), -(h * d3 - u3 * h_dot) / (v * v)


def switching(s: float, phi: float | None) -> float:
    """sign(s) (0 at 0), or ``clip(s / phi, -1, 1)`` inside a boundary layer of width phi."""
    if phi is not None:
        return max(-1.0, min(1.0, s / phi))
    return 1.0 if s > 0.0 else -1.0 if s < 0.0 else 0.0


def _clip(a: float, limit: float) -> float:
    return limit if a > limit else -limit if a < -limit else a


def saturate(accel_m_s2: Vec3, a_max_m_s2: Vec3) -> AccelCommand:
    """Clip each axis to ``[-a_max, a_max]`` (Eq. 2)."""
    cmd = (
        _clip(accel_m_s2[0], a_max_m_s2[0]),
        _clip(accel_m_s2[1], a_max_m_s2[1]),
        _clip(accel_m_s2[2], a_max_m_s2[2]),
    )
    return AccelCommand(
        accel_unsaturated_m_s2=accel_m_s2,
        accel_cmd_m_s2=cmd,
        saturated=(cmd[0] != accel_m_s2[0], cmd[1] != accel_m_s2[1], cmd[2] != accel_m_s2[2]),
    )


def level_flight_accel(
    speed_m_s: float,
    gamma_rad: float,
    cruise_speed_m_s: float,
    a_max_m_s2: Vec3,
    v_min_m_s: float,
    k_speed_per_s: float = 1.0,
    k_gamma_per_s: float = 1.0,
) -> AccelCommand:
    """Fly level at cruise speed on the current course: the no-reference fallback.

    ``a_x = -k_v (v - v_cruise)`` drives the speed to cruise; with
    ``gammadot = -a_y / V``, ``a_y = k_g V gamma`` gives ``gammadot = -k_g gamma``;
    ``a_z = 0`` keeps the course. V is the guarded speed ``max(v, v_min)``.
    """
    speed_guarded = max(speed_m_s, v_min_m_s)
    return saturate(
        (
            -k_speed_per_s * (speed_m_s - cruise_speed_m_s),
            k_gamma_per_s * speed_guarded * gamma_rad,
            0.0,
        ),
        a_max_m_s2,
    )


class FormationController:
    """The stateful controller of one UAV: three differentiators and held angles."""

    __slots__ = (
        "_chi_diff",
        "_eta",
        "_feedforward",
        "_gains",
        "_gamma_diff",
        "_held_chi_rad",
        "_held_gamma_rad",
        "_lead_s",
        "_phi",
        "_speed_diff",
    )

    def __init__(self, gains: ControllerGains) -> None:
        self._gains = gains
        self._feedforward = gains.feedforward is Feedforward.ACCELERATION
        params = gains.differentiator_params()
        self._speed_diff = SecondOrderDifferentiator(params)
        self._gamma_diff = SecondOrderDifferentiator(params)
        self._chi_diff = SecondOrderDifferentiator(params, angle=True)
        self._phi: tuple[float | None, float | None, float | None] = (
            (None, None, None) if gains.boundary_layer is None else gains.boundary_layer
        )
        self._held_chi_rad: float | None = None
        self._held_gamma_rad: float | None = None
        lead = gains.command_filter_lead
        self._lead_s = None if lead is None else lead * params.ramp_lag_s
        self._eta = gains.command_filter_rate_limit

    @property
    def gains(self) -> ControllerGains:
        """The controller's gains."""
        return self._gains

    def reset(self) -> None:
        """Forget the differentiator states and held angles (e.g. on a new reference)."""
        self._speed_diff.reset()
        self._gamma_diff.reset()
        self._chi_diff.reset()
        self._held_chi_rad = None
        self._held_gamma_rad = None

    def _filtered(
        self, v_d: float, chi_d: float, gamma_d: float, periods: int, speed_guarded_m_s: float
    ) -> tuple[float, float, float, float, float, float]:
        """The command filter: each raw reference through its differentiator, with the
        rate limit if any (``eta a_max`` for the speed, ``eta a_max / V`` for the angles:
        Eq. 1's ``chidot = a_z / V``, ``gammadot = -a_y / V``; x1 and x2 both held to
        it, :meth:`SecondOrderDifferentiator.step_rate_limited`), and the references
        ``x1 + lead lag x2`` -- x1 is the input low-passed, and ``lag x2`` puts back the
        lag a ramp has through the filter. Returns the references, then their rates."""
        lead_s, eta = self._lead_s, self._eta
        assert lead_s is not None
        speed, gamma, chi = self._speed_diff, self._gamma_diff, self._chi_diff
        if eta is None:
            v_dot = speed.step(v_d, periods)
            gamma_dot = gamma.step(gamma_d, periods)
            chi_dot = chi.step(chi_d, periods)
        else:
            max_x, max_y, max_z = self._gains.a_max_m_s2
            v_dot = speed.step_rate_limited(v_d, eta * max_x, periods)
            gamma_dot = gamma.step_rate_limited(gamma_d, eta * max_y / speed_guarded_m_s, periods)
            chi_dot = chi.step_rate_limited(chi_d, eta * max_z / speed_guarded_m_s, periods)
        return (
            speed.x1 + lead_s * v_dot,
            wrap_pi(chi.x1 + lead_s * chi_dot),
            gamma.x1 + lead_s * gamma_dot,
            v_dot,
            chi_dot,
            gamma_dot,
        )

    def step(
        self,
        own_pos_ned_m: Vec3,
        own_speed_m_s: float,
        own_chi_rad: float,
        own_gamma_rad: float,
        ref_pos_ned_m: Vec3,
        ref_vel_ned_m_s: Vec3,
        offset_ned_m: Vec3,
        periods: int = 1,
        ref_accel_ned_m_s2: Vec3 | None = None,
    ) -> ControlOutput:
        """One control step of ``periods`` dt (more than one when steps were missed: a
        lost or late telemetry datagram): outer loop, inner references, sliding-mode
        inputs. ``ref_accel_ned_m_s2``: the reference's acceleration, which the
        acceleration feed-forward needs (and nothing else reads)."""
        g = self._gains
        error, u = outer_loop_u(
            own_pos_ned_m, ref_pos_ned_m, ref_vel_ned_m_s, offset_ned_m, g.a_m_s, g.rho_per_m
        )
        held_chi = own_chi_rad if self._held_chi_rad is None else self._held_chi_rad
        held_gamma = own_gamma_rad if self._held_gamma_rad is None else self._held_gamma_rad
        v_d, chi_d, gamma_d = inner_references(u, held_chi, held_gamma)
        self._held_chi_rad = chi_d
        self._held_gamma_rad = gamma_d

        if self._feedforward:
            if ref_accel_ned_m_s2 is None:
                raise ValueError("the acceleration feed-forward needs the reference's acceleration")
            cg = math.cos(own_gamma_rad)
            own_vel = (
                own_speed_m_s * cg * math.cos(own_chi_rad),
                own_speed_m_s * cg * math.sin(own_chi_rad),
                -own_speed_m_s * math.sin(own_gamma_rad),
            )
            u_dot = outer_loop_u_dot(
                error, own_vel, ref_vel_ned_m_s, ref_accel_ned_m_s2, g.a_m_s, g.rho_per_m
            )
            v_d_dot, chi_d_dot, gamma_d_dot = reference_rates(u, u_dot)
        elif self._lead_s is None:
            v_d_dot = self._speed_diff.step(v_d, periods)
            chi_d_dot = self._chi_diff.step(chi_d, periods)
            gamma_d_dot = self._gamma_diff.step(gamma_d, periods)
        else:
            v_d, chi_d, gamma_d, v_d_dot, chi_d_dot, gamma_d_dot = self._filtered(
                v_d, chi_d, gamma_d, periods, max(own_speed_m_s, g.v_min_m_s)
            )

        s_v = own_speed_m_s - v_d
        s_gamma = own_gamma_rad - gamma_d
        s_chi = wrap_pi(own_chi_rad - chi_d)

        k1, k2, k3 = g.k_per_s
        tau1, tau2, tau3 = g.tau
        b1, b2, b3 = g.b
        rho4, rho5, rho6 = g.rho_inner
        phi_v, phi_gamma, phi_chi = self._phi
        tanh = math.tanh
        speed_guarded = max(own_speed_m_s, g.v_min_m_s)
        a_x = v_d_dot - k1 * s_v - tau1 * switching(s_v, phi_v) - b1 * tanh(rho4 * s_v)
        a_y = -speed_guarded * (
            gamma_d_dot
            - k2 * s_gamma
            - tau2 * switching(s_gamma, phi_gamma)
            - b2 * tanh(rho5 * s_gamma)
        )
        a_z = speed_guarded * (
            chi_d_dot - k3 * s_chi - tau3 * switching(s_chi, phi_chi) - b3 * tanh(rho6 * s_chi)
        )
        max_x, max_y, max_z = g.a_max_m_s2
        cmd_x, cmd_y, cmd_z = _clip(a_x, max_x), _clip(a_y, max_y), _clip(a_z, max_z)
        return ControlOutput(
            pos_error_ned_m=error,
            u_ned_m_s=u,
            v_d_m_s=v_d,
            chi_d_rad=chi_d,
            gamma_d_rad=gamma_d,
            v_d_dot_m_s2=v_d_dot,
            chi_d_dot_rad_s=chi_d_dot,
            gamma_d_dot_rad_s=gamma_d_dot,
            s_v_m_s=s_v,
            s_chi_rad=s_chi,
            s_gamma_rad=s_gamma,
            accel_unsaturated_m_s2=(a_x, a_y, a_z),
            accel_cmd_m_s2=(cmd_x, cmd_y, cmd_z),
            saturated=(cmd_x != a_x, cmd_y != a_y, cmd_z != a_z),
        )


def step_leader(
    controller: FormationController,
    path: DesiredPath,
    time_s: float,
    own_pos_ned_m: Vec3,
    own_speed_m_s: float,
    own_chi_rad: float,
    own_gamma_rad: float,
    periods: int = 1,
    point: PathPoint | None = None,
) -> ControlOutput:
    """Leader mode: the reference is the desired path and its exact derivatives, no offset.
    ``point``: the path at ``time_s``, for a caller that has already evaluated it."""
    if point is None:
        point = path.at(time_s)
    return controller.step(
        own_pos_ned_m,
        own_speed_m_s,
        own_chi_rad,
        own_gamma_rad,
        point.pos_ned_m,
        point.vel_ned_m_s,
        (0.0, 0.0, 0.0),
        periods,
        point.accel_ned_m_s2,
    )
