"""Typed, validated configuration of the plant (the simulated world and autopilots).

Models (on ``mavlink_dialect.config_base.Model``) refuse unknown keys, wrong
types, NaN and infinities, and impossible values, with the key path in the
error. ``formation/scenario.py`` builds a ``PlantConfig`` from a
scenario file.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from mavlink_dialect.config_base import (
    Address,
    AutopilotKind,
    HomeConfig,
    Model,
    PositiveVec3,
    SystemId,
    Vec3,
)
from mavlink_dialect.signing_keys import SigningConfig
from sitl_plant.events import EventConfig
from sitl_plant.impairment import ImpairmentConfig


class InitialState(Model):
    """A UAV's state at t = 0 (paper Tables 2 and 3)."""

    pos_ned_m: Vec3
    """Position, NED, metres."""
    v_m_s: float = Field(default=0.0, ge=0)
    """Speed, m/s."""
    chi_deg: float = 0.0
    """Course (flight-path yaw), degrees from north, positive towards east."""
    gamma_deg: float = Field(default=0.0, gt=-90, lt=90)
    """Flight-path angle, degrees, positive climbing."""

    @property
    def state(self) -> tuple[float, float, float, float, float, float]:
        """``[x, y, z, v, chi, gamma]`` with angles in radians (paper Eq. 1)."""
        x, y, z = self.pos_ned_m
        return (x, y, z, self.v_m_s, math.radians(self.chi_deg), math.radians(self.gamma_deg))


class LinksConfig(Model):
    """Impairment of each channel of one vehicle (default: perfect links)."""

    camera: ImpairmentConfig = Field(default_factory=ImpairmentConfig)
    """Plant -> companion camera stream."""
    uplink: ImpairmentConfig = Field(default_factory=ImpairmentConfig)
    """Companion -> autopilot."""
    downlink: ImpairmentConfig = Field(default_factory=ImpairmentConfig)
    """Autopilot -> companion."""
    gcs: ImpairmentConfig = Field(default_factory=ImpairmentConfig)
    """Autopilot -> ground station (what the station sends is impaired by the scenario's
    ``links.gcs``, see ``PlantConfig.gcs_inbound``)."""


class ArduPlaneEmulation(Model):
    """The emulated ArduPlane's inner loop and parameters (``sitl_plant/ardupilot.py``).

    Defaults: the roll response measured on a real ArduPlane SITL (63 % of a step in
    0.51-0.66 s, ``../shared/AUTOPILOTS.md``); the TECS time constants are faster than
    the real 5.4 s of the default plane so that the paper's small scale can be flown
    (a scenario at a real aircraft's scale sets its own).
    """

    roll_time_constant_s: float = Field(default=0.5, gt=0)
    """First-order response of the bank angle to the commanded one."""
    roll_limit_deg: float = Field(default=45.0, gt=0, lt=90)
    """ROLL_LIMIT_DEG: commanded bank angles are clamped to it."""
    speed_time_constant_s: float = Field(default=1.0, gt=0)
    """TECS: first-order tracking of the airspeed target (GUIDED_CHANGE_SPEED)."""
    height_time_constant_s: float = Field(default=1.0, gt=0)
    """TECS: the climb rate asked for is the height error over this."""
    pitch_time_constant_s: float = Field(default=0.3, gt=0)
    """TECS: first-order response of the flight-path angle to the one the climb rate needs."""
    climb_rate_max_m_s: float = Field(default=5.0, gt=0)
    """TECS_CLMB_MAX."""
    sink_rate_max_m_s: float = Field(default=5.0, gt=0)
    """TECS_SINK_MAX."""
    airspeed_min_m_s: float = Field(default=0.5, gt=0)
    """AIRSPEED_MIN: GUIDED_CHANGE_SPEED below it is refused."""
    airspeed_max_m_s: float = Field(default=30.0, gt=0)
    """AIRSPEED_MAX: GUIDED_CHANGE_SPEED above it is refused."""
    trim_throttle_pct: float = Field(default=45.0, ge=0, le=100)
    """TRIM_THROTTLE (ArduPlane's default 45 %): a SET_ATTITUDE_TARGET thrust is applied
    only when it is above 1, as a speed target of cruise * throttle / TRIM_THROTTLE."""
    pitch_min_deg: float = Field(default=-60.0, gt=-90, lt=0)
    """PTCH_LIM_MIN_DEG (ArduPlane's default -25; wider here: the paper's case 1 descends
    at about 35 deg): the flight-path angle TECS or a forced pitch asks for is within it."""
    pitch_max_deg: float = Field(default=60.0, gt=0, lt=90)
    """PTCH_LIM_MAX_DEG (ArduPlane's default 20; wider here, as ``pitch_min_deg``)."""
    loiter_radius_m: float = Field(default=60.0, gt=0)
    """WP_LOITER_RAD: the radius of LOITER, CIRCLE, RTL, AUTO and of GUIDED's waypoint
    (clockwise, as a positive WP_LOITER_RAD)."""
    nav_period_s: float = Field(default=4.0, gt=0)
    """Like NAVL1_PERIOD (ArduPlane's default 17 s, for real aircraft; shorter here for
    the paper's scale): the period of the loiter and heading controllers'
    path-following law (``sitl_plant/inner_loop.py``)."""
    nav_damping: float = Field(default=0.75, gt=0)
    """NAVL1_DAMPING."""

    @model_validator(mode="after")
    def _airspeeds(self) -> ArduPlaneEmulation:
        if self.airspeed_min_m_s >= self.airspeed_max_m_s:
            raise ValueError("airspeed_min_m_s must be below airspeed_max_m_s")
        return self


class Px4Emulation(Model):
    """The emulated PX4 fixed-wing offboard inner loop (``sitl_plant/px4.py``)."""

    roll_time_constant_s: float = Field(default=0.3, gt=0)
    """First-order response of the bank angle to the commanded one."""
    roll_limit_deg: float = Field(default=50.0, gt=0, lt=90)
    """FW_R_LIM."""
    path_period_s: float = Field(default=2.0, gt=0)
    """NPFG_PERIOD-like: the lateral path-following law's period (smaller is tighter)."""
    path_damping: float = Field(default=0.7, gt=0)
    """NPFG_DAMPING."""
    speed_time_constant_s: float = Field(default=1.0, gt=0)
    """TECS: first-order tracking of the cruise airspeed (FW_AIRSPD_TRIM: the vehicle's
    ``cruise_speed_m_s``; offboard cannot command another)."""
    height_time_constant_s: float = Field(default=1.0, gt=0)
    pitch_time_constant_s: float = Field(default=0.3, gt=0)
    climb_rate_max_m_s: float = Field(default=5.0, gt=0)
    """FW_T_CLMB_MAX."""
    sink_rate_max_m_s: float = Field(default=5.0, gt=0)
    """FW_T_SINK_MAX."""
    pitch_min_deg: float = Field(default=-60.0, gt=-90, lt=0)
    """FW_P_LIM_MIN (PX4's default -30; wider here: the paper's case 1 descends at about
    35 deg): TECS asks for no steeper descent."""
    pitch_max_deg: float = Field(default=60.0, gt=0, lt=90)
    """FW_P_LIM_MAX (PX4's default 30; wider here, as ``pitch_min_deg``)."""


class VehicleConfig(Model):
    """One simulated UAV and its autopilot."""

    sysid: SystemId
    """MAVLink system id (the plant's vehicle index is sysid - 1 by default order)."""
    initial: InitialState
    a_max_m_s2: PositiveVec3 = (5.0, 5.0, 5.0)
    """Input bounds of Eq. (2): |a_x|, |a_y|, |a_z| in m/s^2."""
    v_min_m_s: float = Field(default=0.5, gt=0)
    """Guard of Eq. (1): chi and gamma rates divide by max(v, v_min)."""
    cruise_speed_m_s: float = Field(default=1.5, gt=0)
    """Speed the autopilot holds in position mode and after a failsafe."""
    setpoint_timeout_s: float = Field(default=1.0, gt=0)
    """Offboard setpoint-loss timeout in simulation time (as PX4's COM_OF_LOSS_T)."""
    link: Address
    """Where the plant binds this vehicle's companion link."""
    camera_to: Address
    """Where the plant sends this vehicle's camera packets (its companion listens)."""
    expects_companion: bool = True
    """In lockstep, wait for this vehicle's companion before the first step."""
    links: LinksConfig = Field(default_factory=LinksConfig)
    autopilot: AutopilotKind = "generic"
    """Which autopilot the plant emulates for this vehicle (``docs/autopilots.md``)."""
    ardupilot: ArduPlaneEmulation = Field(default_factory=ArduPlaneEmulation)
    """Used when ``autopilot`` is ``ardupilot``."""
    px4: Px4Emulation = Field(default_factory=Px4Emulation)
    """Used when ``autopilot`` is ``px4``."""
    tcp: Address | None = None
    """Where the plant also serves this vehicle's companion link over TCP (as ArduPilot
    SITL's SERIAL0 on 5760 + 10 * instance); None: UDP only."""
    signing: SigningConfig | None = None
    """MAVLink 2 signing of this vehicle's channels; None: unsigned (issue 14)."""
    companion_address: Address | None = None
    """The only address the UDP link takes setpoints and commands from, from the start,
    and the only host its TCP endpoint takes clients from (a name is looked up again
    every second: ``sitl_plant/destinations.py``); None: the first that speaks validly
    for the companion (``sitl_plant/peer_policy.py``)."""


def load_signing_keys(config: PlantConfig) -> dict[int, bytes]:
    """The signing key of every vehicle whose ``signing`` is set, by index (read from
    its file or variable; ``ValueError`` naming the vehicle when one is refused)."""
    keys = {}
    for index, vehicle in enumerate(config.vehicles):
        if vehicle.signing is not None:
            try:
                keys[index] = vehicle.signing.load_key()
            except ValueError as exc:
                raise ValueError(f"vehicle {vehicle.sysid}: {exc}") from None
    return keys


class OcclusionConfig(Model):
    """Neighbours hidden behind nearer UAVs, every UAV's body a sphere (issue 13)."""

    enabled: bool = False
    """True: a neighbour covered, as its observer sees it, by a nearer UAV is not detected."""
    body_radius_m: float = Field(default=0.5, gt=0)
    """Radius of the sphere that stands for every UAV's body."""


class CameraConfig(Model):
    """The camera of every UAV (paper Section 2.2, Table 1)."""

    enabled: bool = True
    """False: the plant simulates no camera (``formation camera`` may do it instead)."""

    rate_hz: float = Field(default=100.0, gt=0)
    """Frame rate."""
    latency_s: float = Field(default=0.004, ge=0, le=1.0)
    """A frame describes the world as it was this long before it is delivered."""
    range_sigma_m: float = Field(default=0.05, ge=0)
    """1-sigma Gaussian noise on range."""
    angle_sigma_rad: float = Field(default=0.005, ge=0)
    """1-sigma Gaussian noise on azimuth and on elevation."""
    fov_azimuth_half_deg: float = Field(default=180.0, gt=0, le=180)
    """Half-angle of the field of view in azimuth about the body x axis (180 = all around)."""
    fov_elevation_half_deg: float = Field(default=90.0, gt=0, le=90)
    """Half-angle of the field of view in elevation (90 = all around)."""
    range_min_m: float = Field(default=0.3, ge=0)
    """Closer neighbours are not detected."""
    range_max_m: float = Field(default=100.0, gt=0)
    """Farther neighbours are not detected."""
    dropout_probability: float = Field(default=0.0, ge=0, le=1)
    """Probability that a detection inside the field of view and range, not occluded, is lost."""
    occlusion: OcclusionConfig = Field(default_factory=OcclusionConfig)
    """Nearer UAVs hiding farther ones (off by default)."""

    @model_validator(mode="after")
    def _range_order(self) -> CameraConfig:
        if self.range_min_m >= self.range_max_m:
            raise ValueError("range_min_m must be below range_max_m")
        return self


class StartConfig(Model):
    """How the vehicles boot."""

    armed: bool = False
    """Start armed."""
    mode: Literal["posctl", "offboard"] = "posctl"
    """Start in position mode, or in offboard (the paper's cases run without a ground station)."""


class StreamRates(Model):
    """Telemetry rates of one link, in Hz; 0 switches a stream off.

    LOCAL_POSITION_NED and ATTITUDE go every step on the companion link
    regardless (a companion controls at the step rate).
    """

    heartbeat: float = Field(default=1.0, ge=0)
    sys_status: float = Field(default=1.0, ge=0)
    global_position_int: float = Field(default=5.0, ge=0)
    gps_raw_int: float = Field(default=1.0, ge=0)
    local_position_ned: float = Field(default=5.0, ge=0)
    attitude: float = Field(default=10.0, ge=0)
    vfr_hud: float = Field(default=4.0, ge=0)
    extended_sys_state: float = Field(default=1.0, ge=0)
    battery_status: float = Field(default=0.5, ge=0)
    system_time: float = Field(default=1.0, ge=0)
    position_target_local_ned: float = Field(default=5.0, ge=0)
    home_position: float = Field(default=0.2, ge=0)


def _companion_link_rates() -> StreamRates:
    return StreamRates(
        sys_status=1.0,
        global_position_int=0.0,
        gps_raw_int=0.0,
        vfr_hud=0.0,
        extended_sys_state=1.0,
        battery_status=0.0,
        system_time=1.0,
        position_target_local_ned=10.0,
        home_position=0.0,
    )


class TelemetryConfig(Model):
    companion: StreamRates = Field(default_factory=_companion_link_rates)
    """Streams on each vehicle's companion link."""
    gcs: StreamRates = Field(default_factory=StreamRates)
    """Streams of every vehicle on the ground-station link."""


class LockstepConfig(Model):
    step_timeout_s: float = Field(default=1.0, gt=0)
    """Wall-clock time a step waits for its setpoints before it proceeds (a counted miss)."""
    startup_timeout_s: float = Field(default=30.0, gt=0)
    """Wall-clock time to wait for every expected companion before the first step."""


class PlantConfig(Model):
    """Everything the plant process needs."""

    name: str
    dt_s: float = Field(gt=0, le=1.0)
    """Integration step and telemetry period of the companion link."""
    duration_s: float = Field(gt=0)
    seed: int = Field(ge=0)
    """Seeds the camera noise and dropouts."""
    vehicles: tuple[VehicleConfig, ...] = Field(min_length=1)
    camera: CameraConfig = Field(default_factory=CameraConfig)
    start: StartConfig = Field(default_factory=StartConfig)
    telemetry: TelemetryConfig = Field(default_factory=TelemetryConfig)
    lockstep: LockstepConfig = Field(default_factory=LockstepConfig)
    home: HomeConfig = Field(default_factory=HomeConfig)
    gcs: Address | None = None
    """Ground-station link (udpout): the plant sends every vehicle's traffic there."""
    gcs_inbound: ImpairmentConfig = Field(default_factory=ImpairmentConfig)
    """What the ground station sends: one datagram may address every vehicle, so it is
    impaired before it is routed, by the scenario-wide ``links.gcs``."""
    events: tuple[EventConfig, ...] = ()
    """Scripted events (``sitl_plant.events``)."""

    @model_validator(mode="after")
    def _unique(self) -> PlantConfig:
        sysids = [v.sysid for v in self.vehicles]
        if len(set(sysids)) != len(sysids):
            raise ValueError("vehicle sysids must be unique")
        return self

    @property
    def steps(self) -> int:
        return round(self.duration_s / self.dt_s)
