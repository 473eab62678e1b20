"""Typed, validated configuration of one companion computer.

This is all a companion knows: its own vehicle's system id and limits, whom
it follows and where (or the desired path, for the leader), its estimator
and controller settings, and where its autopilot and camera are on the
network. ``formation companion --config FILE`` reads it from YAML for use
beside a real autopilot; ``formation/scenario.py`` derives it from a
scenario for the simulated formation.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from companion.reference_selection import FormationGeometry, SlotSpec
from mavlink_dialect import ports
from mavlink_dialect.config_base import (
    Address,
    AutopilotKind,
    HomeConfig,
    Model,
    NonNegativeVec3,
    PositiveVec3,
    SystemId,
    Vec3,
)
from mavlink_dialect.signing_keys import SigningConfig


class Term(Model):
    """``amplitude * sin(wavenumber * s + phase)`` (or cos)."""

    amplitude: float
    wavenumber: float
    """Per unit of the series' argument (1/m for g(x), 1/s for f(t))."""
    phase_rad: float = 0.0


class SeriesConfig(Model):
    """``sum(poly[i] s^i) + sum(sin terms) + sum(cos terms)``."""

    poly: tuple[float, ...] = ()
    sin: tuple[Term, ...] = ()
    cos: tuple[Term, ...] = ()


class PathConfig(Model):
    """Desired trajectory of paper Eq. (18): x_d = f(t), y_d = g(x_d), z_d = h(x_d), NED metres."""

    x_of_t: SeriesConfig
    y_of_x: SeriesConfig
    z_of_x: SeriesConfig


class OuterLoopConfig(Model):
    """Eq. (33): u = v_ref - a tanh(rho e)."""

    a: PositiveVec3 = (1.5, 1.5, 1.5)
    """m/s."""
    rho: PositiveVec3 = (1.0, 1.0, 1.0)
    """1/m."""


class InnerLoopConfig(Model):
    """Eqs. (36)-(38); index 1 with s_v, 2 with s_gamma, 3 with s_chi."""

    k: NonNegativeVec3 = (2.0, 2.0, 2.0)
    tau: NonNegativeVec3 = (0.05, 0.05, 0.05)
    b: NonNegativeVec3 = (0.5, 0.5, 0.5)
    rho: PositiveVec3 = (5.0, 5.0, 5.0)
    """rho4, rho5, rho6."""
    boundary_layer: float | None = Field(default=None, gt=0)
    """None: the paper's sign(); phi: sign(s) replaced by clip(s / phi, -1, 1)."""


class DifferentiatorConfig(Model):
    """Eq. (11)."""

    form: Literal["paper", "critical"] = "paper"
    """``paper``: x2dot = -2R^2 (x1 - n) - R x2; ``critical``: -R^2 (x1 - n) - 2R x2."""
    R: float = Field(default=20.0, gt=0)
    """rad/s."""
    initial: Literal["zero", "first_input"] = "zero"
    """The paper starts at x1 = x2 = 0; ``first_input`` starts x1 at the first input."""


class CommandFilterConfig(Model):
    """The inner loop tracks its references through the Eq. (11) differentiators
    (``companion/controller.py``, issue 12): the sliding surfaces are against each
    differentiator's ``x1 + lead lag x2`` instead of the raw reference, and with
    ``rate_limit`` each differentiator (x1's steps and x2) is held to that share of the
    rate its input can deliver."""

    lead: float = Field(default=1.0, ge=0, le=2)
    """How much of the filter's ramp lag (``1 / (2R)`` paper form, ``2 / R`` critical) is
    put back: 0 tracks x1 (a plain low-pass), 1 follows a ramp without lag."""
    rate_limit: float | None = Field(default=None, gt=0, le=1)
    """None: rates unbounded; eta: each differentiator's x1 moves, and its x2 is, at most
    eta a_max_x (speed), eta a_max_y / V (gamma_d) or eta a_max_z / V (chi_d), so that
    (1 - eta) of each input is left to the feedback (the tracked reference x1 + lead lag
    x2 may move faster while x2 changes)."""


class ControllerConfig(Model):
    outer: OuterLoopConfig = Field(default_factory=OuterLoopConfig)
    inner: InnerLoopConfig = Field(default_factory=InnerLoopConfig)
    differentiator: DifferentiatorConfig = Field(default_factory=DifferentiatorConfig)
    feedforward: Literal["none", "acceleration"] = "none"
    """``none``: the inner references' derivatives come from the Eq. (11) differentiators
    (the paper); ``acceleration``: from the chain rule through Eq. (33) with the
    reference's acceleration (the path's, or the estimator's), the differentiators
    unused (``companion/controller.py``). Followers need ``estimator.process_model:
    constant_acceleration``."""
    delay_compensation: bool = True
    """Act on where the vehicle and its reference will be when the command acts: the loop
    delay measured from the autopilot's echo of the commands (``companion/loop_delay.py``),
    the vehicle flown there with the commands already sent. With no echo (or no delay)
    it acts on the telemetry as it is; in real time the telemetry's age is flown over."""
    command_filter: CommandFilterConfig | None = None
    """None: the paper's references; else the command filter (differentiators only: not
    with ``feedforward: acceleration``)."""

    @model_validator(mode="after")
    def _command_filter(self) -> ControllerConfig:
        if self.command_filter is None:
            return self
        if self.feedforward == "acceleration":
            raise ValueError(
                "command_filter filters the differentiators, which "
                "feedforward: acceleration replaces: choose one"
            )
        if self.differentiator.initial == "zero":
            # With the filter x1 is the reference the surfaces track: started at zero it
            # would ask for v_d = 0 and chi_d = 0 at the first step (and after every
            # change of reference), a full-authority turn the wrong way.
            raise ValueError(
                "command_filter needs differentiator.initial: first_input "
                "(its x1 is the reference the inner loop tracks)"
            )
        return self


class EstimatorConfig(Model):
    process_model: Literal["constant_velocity", "constant_acceleration"] = "constant_velocity"
    """``constant_velocity``: Eqs. (4)/(6), 6 states; ``constant_acceleration``: 9 states,
    the reference's acceleration estimated too (``companion/process_models.py``)."""
    accel_sigma_m_s2: float = Field(default=2.0, gt=0)
    """White-acceleration process noise of the reference's motion (constant velocity)."""
    jerk_sigma_m_s3: float = Field(default=20.0, gt=0)
    """White-jerk process noise of the reference's motion (constant acceleration)."""
    initial_accel_sigma_m_s2: float = Field(default=2.0, gt=0)
    """1-sigma of the reference's acceleration when the filter starts from one detection
    (constant acceleration; its mean is zero)."""
    initial_velocity_sigma_m_s: float = Field(default=3.0, gt=0)
    """1-sigma of the reference's velocity when the filter starts from one detection."""
    gate_nis: float = Field(default=16.27, gt=0)
    """Measurements with a larger normalised innovation squared are rejected (3 dof, 99.9%)."""
    reinit_after_rejections: int = Field(default=10, ge=1)
    """A restart of the filter needs at least this many rejections in a row..."""
    restart_window_s: float = Field(default=0.1, ge=0, le=10)
    """...spanning at least this long (image time): persistent inconsistency, not a burst
    of jittered or mispaired measurements."""
    start_detections: int = Field(default=3, ge=1, le=100)
    """A track starts with a position and velocity fitted through this many detections
    (1: from its first detection at zero velocity, the paper's filter)..."""
    start_span_s: float = Field(default=0.05, ge=0, le=5)
    """...spanning at least this long (image time)."""
    rerun_window_s: float = Field(default=0.5, ge=0, le=5)
    """A measurement that arrives after later ones is used if it is at most this much older
    than the filter's state (the filter runs the later ones again); older ones are dropped
    as out of sequence."""
    coast_time_s: float = Field(default=1.0, ge=0)
    """After the last detection, track the prediction this long, then fly level."""
    pairing_wait_s: float | None = Field(default=None, ge=0, le=1)
    """Real time: how long a camera packet newer than the newest telemetry waits for the
    telemetry of its image time before its pose is extrapolated; None: 1.5 telemetry
    periods as measured, at most 0.1 s (lockstep always waits: the telemetry comes)."""


class VehicleLimits(Model):
    """What the companion knows of its vehicle's flight envelope."""

    a_max_m_s2: PositiveVec3 = (5.0, 5.0, 5.0)
    """Eq. (2) bounds of (a_x, a_y, a_z)."""
    v_min_m_s: float = Field(default=0.5, gt=0)
    """Speed guard: V = max(v, v_min) in Eqs. (37)-(38)."""
    cruise_speed_m_s: float = Field(default=1.5, gt=0)
    """Speed of level flight before the reference is seen and after it is lost."""


class EngagementConfig(Model):
    """When the companion takes control of its vehicle (again)."""

    reengage_after_failsafe: bool = False
    """After the autopilot's setpoint-loss failsafe (its HEARTBEAT in another mode with
    ``MAV_STATE_CRITICAL``, as PX4 reports a failsafe), ask for offboard again. Never after
    a mode change by someone else (a ground station's: the pilot wins)."""
    retry_s: float = Field(default=1.0, gt=0)
    """A mode or arming request not acknowledged is repeated this often (vehicle time)."""


def check_airspeed_range(low_m_s: float | None, high_m_s: float | None) -> None:
    """An autopilot's airspeed bounds, as a profile is told them: the lower below the upper."""
    if low_m_s is not None and high_m_s is not None and low_m_s >= high_m_s:
        raise ValueError("airspeed_min_m_s must be below airspeed_max_m_s")


class ArduPilotOutput(Model):
    """What the ``ardupilot`` profile sends (``companion/outputs/ardupilot.py``)."""

    roll_limit_deg: float = Field(default=45.0, gt=0, lt=90)
    """The bank angle asked for is clamped to this (at most the autopilot's ROLL_LIMIT_DEG)."""
    speed_horizon_s: float = Field(default=1.0, gt=0)
    """Speed target = v + a_x * this (the autopilot's speed time constant: a first-order
    speed loop then gives the acceleration asked for)."""
    altitude_lead_s: float = Field(default=1.0, ge=0)
    """Height target = the slot's height + its climb rate * this (a first-order height
    loop of this time constant then tracks a climbing slot without lag)."""
    speed_deadband_m_s: float = Field(default=0.05, ge=0)
    """A new speed target is sent only when it differs from the last one by more."""
    altitude_deadband_m: float = Field(default=0.05, ge=0)
    """A new height target is sent only when it differs from the last one by more."""
    command_period_s: float = Field(default=0.1, ge=0.1)
    """GUIDED_CHANGE_SPEED / _ALTITUDE at most this often each (<= 10 Hz, as ArduPilot's
    navigation loop runs)."""
    airspeed_min_m_s: float | None = Field(default=None, gt=0)
    """The autopilot's AIRSPEED_MIN (ArduPlane answers FAILED below it): speed targets are
    kept at or above it and ``limits.v_min_m_s``; None: ``limits.v_min_m_s`` only."""
    airspeed_max_m_s: float | None = Field(default=None, gt=0)
    """The autopilot's AIRSPEED_MAX (FAILED above it): speed targets are kept at or below
    it; None: no upper bound."""

    @model_validator(mode="after")
    def _airspeeds(self) -> ArduPilotOutput:
        check_airspeed_range(self.airspeed_min_m_s, self.airspeed_max_m_s)
        return self


class Px4Output(Model):
    """What the ``px4`` profile sends (``companion/outputs/px4.py``)."""

    horizon_s: float = Field(default=0.0, ge=0, le=5.0)
    """The setpoint is the own path predicted this far ahead under the commanded
    acceleration (0: the present state, with the acceleration as curvature)."""
    altitude_lead_s: float | None = Field(default=None, ge=0)
    """None: the setpoint's z is the prediction's (with ``horizon_s`` 0, the present
    altitude: held). A number: z is the desired position's (the slot's) plus its
    vertical rate times this, as the ``ardupilot`` profile's height target -- PX4's
    TECS flies the setpoint's altitude, so only this lets it follow a climbing slot."""
    trim_airspeed_control: bool = False
    """Opt-in speed channel: PX4 fixed-wing offboard flies FW_AIRSPD_TRIM (the setpoint's
    cruising speed is NaN, DO_CHANGE_SPEED is not applied), but a runtime change of that
    parameter is read by the next control cycle. With this, the companion writes
    ``PARAM_SET FW_AIRSPD_TRIM`` = v + a_x * ``speed_horizon_s`` (the cruise speed while no
    reference is seen) while the vehicle is in OFFBOARD. A parameter write, not a
    setpoint: it persists (saved to storage, survives a reboot) and also sets the speed
    of position mode and of the failsafes (``companion/outputs/px4.py``)."""
    speed_horizon_s: float = Field(default=1.0, gt=0)
    """Trim target = v + a_x * this (the autopilot's speed time constant)."""
    speed_deadband_m_s: float = Field(default=0.05, ge=0)
    """A new trim is written only when it differs from the last one written by more."""
    param_period_s: float = Field(default=0.5, ge=0.1)
    """At most one FW_AIRSPD_TRIM write this often (default 2 Hz, never above 10 Hz).
    Each changed value publishes ``parameter_update`` (every PX4 module re-reads its
    parameters, the logger logs it) and asks for a save of the whole parameter set,
    which PX4 itself holds to one every 2 s at most (flash-stored parameters: none
    until disarmed) -- so a faster write costs CPU and link, not more storage writes."""
    airspeed_min_m_s: float | None = Field(default=None, gt=0)
    """The autopilot's FW_AIRSPD_MIN: trims are kept at or above it and
    ``limits.v_min_m_s`` (PX4 clamps the trim it flies to FW_AIRSPD_MIN..MAX; a write
    beyond them is stored but flies the bound). None: ``limits.v_min_m_s`` only."""
    airspeed_max_m_s: float | None = Field(default=None, gt=0)
    """The autopilot's FW_AIRSPD_MAX: trims are kept at or below it; None: no bound."""

    @model_validator(mode="after")
    def _airspeeds(self) -> Px4Output:
        check_airspeed_range(self.airspeed_min_m_s, self.airspeed_max_m_s)
        return self


OffsetFrame = Literal["ned", "reference_velocity"]
"""``ned``: offsets in NED (the paper's); ``reference_velocity``: in the reference's velocity
frame, x ahead, y right, z down (``companion/offsets.py``)."""
ReferenceSelection = Literal["fixed", "auto"]
"""``fixed``: always the designated reference; ``auto``: the best neighbour in sight when
it is lost (``companion/reference_selection.py``)."""


class FormationSlotConfig(Model):
    """One UAV of the designed formation, as every companion with ``auto`` knows it."""

    sysid: SystemId
    reference_sysid: SystemId | None = None
    """Its designated reference; None: the leader."""
    offset_ned_m: Vec3 = (0.0, 0.0, 0.0)
    """Relative to its designated reference, in ``offset_frame``'s axes, m."""
    offset_frame: OffsetFrame = "ned"


class AutoReferenceConfig(Model):
    """Settings of ``reference_selection: auto``."""

    hold_time_s: float = Field(default=1.0, ge=0)
    """The designated reference must be seen this long without a break before the UAV
    switches back to it."""
    max_tracks: int = Field(default=8, ge=1, le=64)
    """Neighbours tracked at once, each with its own EKF (the one seen longest ago is
    dropped for a new one; never the reference in use)."""


class CompanionNetwork(Model):
    autopilot: Address = Field(
        default_factory=lambda: Address(host=ports.DEFAULT_HOST, port=ports.LINK_BASE_PORT)
    )
    """Where the autopilot's MAVLink link listens (the companion sends there first)."""
    camera_listen: Address = Field(
        default_factory=lambda: Address(host=ports.DEFAULT_HOST, port=ports.CAMERA_BASE_PORT)
    )
    """Where the companion receives camera packets."""
    link: str | None = None
    """The autopilot's MAVLink link as a URL -- ``udpout:HOST:PORT`` (the default, to
    ``autopilot``), ``udp:HOST:PORT`` (listen there, answer the sender) or
    ``tcp:HOST:PORT`` (as ArduPilot SITL serves on 5760 + 10 * instance); overrides
    ``autopilot``."""


class CompanionConfig(Model):
    """One companion computer."""

    sysid: SystemId
    """System id of its own vehicle."""
    role: Literal["leader", "follower"]
    reference_sysid: SystemId | None = None
    """Followers: the neighbour it keeps formation on."""
    offset_ned_m: Vec3 = (0.0, 0.0, 0.0)
    """Followers: where to fly relative to the reference, metres along ``offset_frame``'s
    axes (NED by default)."""
    offset_frame: OffsetFrame = "ned"
    """Followers: ``ned`` (the paper's), or ``reference_velocity``: the offset turns with
    the reference's estimated velocity (x ahead, y right, z down)."""
    offset_course_filter_s: float = Field(default=1.0, ge=0, le=60)
    """``reference_velocity``: time constant of the lag the reference's course passes
    through before it turns the offset (0: none; ``companion/offsets.py``), s."""
    reference_selection: ReferenceSelection = "fixed"
    """Followers: ``auto`` switches to another neighbour in sight when the reference has
    been out of sight longer than the coast time, and back (needs ``formation``)."""
    formation: tuple[FormationSlotConfig, ...] = ()
    """The designed formation, every UAV's reference and offset (``auto`` needs it)."""
    auto_reference: AutoReferenceConfig = Field(default_factory=AutoReferenceConfig)
    signing: SigningConfig | None = None
    """MAVLink 2 signing of its channels (the companion link, the camera stream); the
    key is read by the runner, never stored here."""
    path: PathConfig | None = None
    """Leader: the desired trajectory."""
    control_period_s: float = Field(default=0.01, gt=0, le=1.0)
    """Control step; also the step of the differentiators."""
    lockstep: bool = False
    """Answer every telemetry step with exactly one setpoint stamped with its time."""
    engage: bool = True
    """Ask the autopilot for offboard mode and arming until it acknowledges."""
    engagement: EngagementConfig = Field(default_factory=EngagementConfig)
    limits: VehicleLimits = Field(default_factory=VehicleLimits)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    estimator: EstimatorConfig = Field(default_factory=EstimatorConfig)
    network: CompanionNetwork = Field(default_factory=CompanionNetwork)
    autopilot: AutopilotKind = "generic"
    """Which autopilot it flies: the wire format of its outputs and how it engages
    (``docs/autopilots.md``)."""
    ardupilot: ArduPilotOutput = Field(default_factory=ArduPilotOutput)
    px4: Px4Output = Field(default_factory=Px4Output)
    own_state_source: Literal["local", "global"] = "local"
    """``local``: its own state from LOCAL_POSITION_NED; ``global``: from
    GLOBAL_POSITION_INT around ``home`` (separate SITL instances have separate local
    origins; the formation's frame is the one around ``home``)."""
    home: HomeConfig = Field(default_factory=HomeConfig)
    """Origin of the formation's NED frame (``own_state_source: global``)."""
    path_time_origin: Literal["boot", "engaged"] = "boot"
    """Leader: the desired path's t = 0. ``boot``: the autopilot's boot (its
    ``time_boot_ms``; this plant starts the flight there); ``engaged``: the first control
    step with the vehicle armed in the profile's mode -- a real SITL instance boots, takes
    off and loiters minutes before the formation starts. Until then the leader holds the
    path's start."""

    @model_validator(mode="after")
    def _role(self) -> CompanionConfig:
        if self.role == "follower":
            check_feedforward(self.controller, self.estimator)
        if self.role == "leader" and self.path is None:
            raise ValueError("a leader needs a path")
        if self.role == "follower" and self.reference_sysid is None:
            raise ValueError("a follower needs a reference_sysid")
        if self.reference_sysid == self.sysid:
            raise ValueError("a UAV cannot follow itself")
        if self.role == "follower" and self.reference_selection == "auto":
            self._check_formation()
        if self.own_state_source == "global" and "home" not in self.model_fields_set:
            # A default origin would put a real vehicle thousands of km from it.
            raise ValueError("own_state_source global needs home: the formation frame's origin")
        return self

    def _check_formation(self) -> None:
        """``auto``: the formation holds this UAV as configured, one offset frame throughout
        (slots are composed by adding offsets), and no cycle."""
        own = [slot for slot in self.formation if slot.sysid == self.sysid]
        if not own:
            raise ValueError("reference_selection auto needs formation: every UAV's slot")
        mine = own[0]
        if mine.reference_sysid != self.reference_sysid or mine.offset_ned_m != self.offset_ned_m:
            raise ValueError("formation: this UAV's entry differs from its reference and offset")
        followers = [slot for slot in self.formation if slot.reference_sysid is not None]
        if any(slot.offset_frame != self.offset_frame for slot in followers):
            raise ValueError("formation: reference_selection auto needs one offset_frame for all")
        check_formation_tree(self.formation)


def check_formation_tree(formation: tuple[FormationSlotConfig, ...]) -> None:
    """One UAV per entry, every reference in the formation, no cycle."""
    FormationGeometry.from_slots(
        SlotSpec(s.sysid, s.reference_sysid, s.offset_ned_m) for s in formation
    )


def check_feedforward(controller: ControllerConfig, estimator: EstimatorConfig) -> None:
    """A follower's acceleration feed-forward needs an estimator that estimates one."""
    if controller.feedforward == "acceleration" and estimator.process_model != (
        "constant_acceleration"
    ):
        raise ValueError(
            "controller.feedforward: acceleration needs estimator.process_model: "
            "constant_acceleration (the constant-velocity model estimates no acceleration)"
        )
