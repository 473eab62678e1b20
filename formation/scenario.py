"""Scenario files: a whole formation -- world, vehicles, cameras, companions -- in one YAML.

``load_scenario`` validates everything before anything starts: unknown
keys, wrong types, missing values and impossible values (a negative step,
NaN, a reference to a UAV that does not exist, a cycle in who follows whom,
two vehicles on one port) are refused with the key path. From a valid
scenario, ``plant_config`` and ``companion_config`` derive what each process
needs. The vehicle index (0-based, the order of ``vehicles``) fixes the
default ports: link ``link_base_port + index``, camera
``camera_base_port + index``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from companion.config import (
    ArduPilotOutput,
    AutoReferenceConfig,
    CompanionConfig,
    CompanionNetwork,
    ControllerConfig,
    EngagementConfig,
    EstimatorConfig,
    FormationSlotConfig,
    OffsetFrame,
    PathConfig,
    Px4Output,
    ReferenceSelection,
    VehicleLimits,
    check_feedforward,
)
from formation.config_loading import ConfigError, load_mapping, validate
from mavlink_dialect import ports
from mavlink_dialect.config_base import (
    Address,
    AutopilotKind,
    HomeConfig,
    Model,
    Port,
    SystemId,
    Vec3,
)
from mavlink_dialect.signing_keys import SigningConfig
from sitl_plant.config import (
    ArduPlaneEmulation,
    CameraConfig,
    InitialState,
    LinksConfig,
    LockstepConfig,
    PlantConfig,
    Px4Emulation,
    StartConfig,
    TelemetryConfig,
    VehicleConfig,
)
from sitl_plant.events import CompanionKill, CompanionRestart, EventConfig


class VehicleDefaults(Model):
    limits: VehicleLimits = Field(default_factory=VehicleLimits)
    setpoint_timeout_s: float = Field(default=1.0, gt=0)
    """Offboard setpoint-loss timeout in simulation time (PX4's COM_OF_LOSS_T)."""
    autopilot: AutopilotKind = "generic"
    """Which autopilot the plant emulates (``vehicles[i].autopilot`` overrides)."""
    ardupilot: ArduPlaneEmulation = Field(default_factory=ArduPlaneEmulation)
    """The emulated ArduPlane's inner loop and parameters."""
    px4: Px4Emulation = Field(default_factory=Px4Emulation)
    """The emulated PX4's inner loop and parameters."""
    reference_selection: ReferenceSelection = "fixed"
    """Followers' reference selection (``vehicles[i].reference_selection`` overrides)."""
    signing: SigningConfig | None = None
    """MAVLink 2 signing of every vehicle's channels (``vehicles[i].signing`` overrides);
    None: unsigned."""


class CompanionSettings(Model):
    """What every companion of the scenario speaks to its autopilot."""

    autopilot: AutopilotKind | None = None
    """The output profile; None: the one of each UAV's own autopilot (a mismatch is
    allowed, e.g. to see an ArduPlane ignore generic setpoints)."""
    ardupilot: ArduPilotOutput = Field(default_factory=ArduPilotOutput)
    px4: Px4Output = Field(default_factory=Px4Output)
    own_state_source: Literal["local", "global"] = "local"
    """``global``: each companion takes its state from GLOBAL_POSITION_INT around ``home``."""
    path_time_origin: Literal["boot", "engaged"] = "boot"
    """The leader's path starts at its autopilot's boot, or once it is engaged (real SITL
    instances boot and take off long before the formation starts)."""


class VehicleEntry(Model):
    sysid: SystemId
    role: Literal["leader", "follower"] = "follower"
    reference_sysid: SystemId | None = None
    """Followers: the neighbour this UAV keeps formation on (it must see it)."""
    offset_ned_m: Vec3 = (0.0, 0.0, 0.0)
    """Followers: position relative to the reference, metres along ``offset_frame``'s
    axes (NED by default)."""
    offset_frame: OffsetFrame = "ned"
    """Followers: ``ned`` (the paper's: the slot does not turn), or ``reference_velocity``
    (x ahead, y right, z down of the reference's velocity: a wedge stays a wedge in turns)."""
    reference_selection: ReferenceSelection | None = None
    """Overrides ``vehicle_defaults.reference_selection``."""
    signing: SigningConfig | None = None
    """Overrides ``vehicle_defaults.signing`` (the whole of it)."""
    initial: InitialState
    limits: VehicleLimits | None = None
    """Overrides ``vehicle_defaults.limits``."""
    companion: bool = True
    """A companion process flies this UAV (``formation run`` starts it)."""
    link_port: Port | None = None
    """Overrides ``network.link_base_port + index``."""
    camera_port: Port | None = None
    """Overrides ``network.camera_base_port + index``."""
    camera_host: str | None = None
    """Overrides ``network.companion_host``: where this UAV's companion listens for its
    camera (e.g. its container's name in docker compose)."""
    links: LinksConfig = Field(default_factory=LinksConfig)
    """This UAV's channels: the scenario's ``links``, overridden key by key (merged
    before validation, see ``Scenario``)."""
    autopilot: AutopilotKind | None = None
    """Overrides ``vehicle_defaults.autopilot``."""
    tcp_port: Port | None = None
    """Serve this UAV's link on TCP here too (overrides ``network.tcp_base_port +
    network.tcp_port_step * index``, and serves it whatever ``network.serve_tcp``)."""
    companion_address: Address | None = None
    """``HOST:PORT`` (an IPv4 address or a host name, looked up again every second):
    the only sender this UAV's UDP link takes setpoints and commands from, from the
    start and for good, and the only host its TCP endpoint takes clients from; None: the
    first that speaks validly for its companion (docs/security.md). For a companion of
    your own (``formation plant``): ``formation run`` and ``compose`` refuse it."""

    @field_validator("companion_address", mode="before")
    @classmethod
    def _host_port(cls, value: Any) -> Any:
        if not isinstance(value, str):
            return value  # a mapping {host, port} is validated as an Address
        host, sep, port = value.rpartition(":")
        if not sep or not host or not port.isdigit():
            raise ValueError(f"expected HOST:PORT, got {value!r}")
        return {"host": host, "port": int(port)}


class NetworkConfig(Model):
    host: str = ports.DEFAULT_HOST
    """Where the plant binds the companion links."""
    companion_host: str = ports.DEFAULT_HOST
    """Where the companions listen for camera packets; ``{sysid}`` in it is replaced by
    each UAV's system id (``companion-{sysid}`` names docker compose services)."""
    link_base_port: Port = ports.LINK_BASE_PORT
    camera_base_port: Port = ports.CAMERA_BASE_PORT
    serve_tcp: Literal["ardupilot", "all", "none"] = "ardupilot"
    """Which vehicles also serve their link on TCP (as ArduPilot SITL's SERIAL0 does):
    the ``ardupilot`` ones, every one, or none (a vehicle's ``tcp_port`` serves it)."""
    tcp_base_port: Port = ports.TCP_BASE_PORT
    tcp_port_step: int = Field(default=ports.TCP_PORT_STEP, ge=1, le=1000)
    """TCP port of vehicle ``index``: ``tcp_base_port + tcp_port_step * index``."""


class MetricsConfig(Model):
    settle_threshold_m: float = Field(default=0.5, gt=0)
    """A UAV has settled once its error stays below this."""


class SupervisionConfig(Model):
    """What ``formation run`` does when a companion process dies unplanned."""

    restart: Literal["never", "on_failure"] = "never"
    """``on_failure``: start a new companion for that UAV; ``never``: the UAV's autopilot
    is left to its failsafe, and the run ends with exit status 1."""
    restart_delay_s: float = Field(default=1.0, ge=0, le=86400)
    """Simulation time from the death to the restart."""
    max_restarts: int = Field(default=3, ge=0)
    """Restarts of one UAV's companion at most: one that dies at every start is left
    dead after these."""


class Scenario(Model):
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""
    seed: int = Field(default=0, ge=0)
    dt_s: float = Field(gt=0, le=1.0)
    """Simulation step; lockstep stamps steps in whole milliseconds, so dt is one or more ms."""
    duration_s: float = Field(gt=0)
    path: PathConfig | None = None
    """The leader's desired trajectory (paper Eq. 18)."""
    vehicle_defaults: VehicleDefaults = Field(default_factory=VehicleDefaults)
    vehicles: tuple[VehicleEntry, ...] = Field(min_length=1)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    estimator: EstimatorConfig = Field(default_factory=EstimatorConfig)
    camera: CameraConfig = Field(default_factory=CameraConfig)
    start: StartConfig = Field(default_factory=StartConfig)
    telemetry: TelemetryConfig = Field(default_factory=TelemetryConfig)
    lockstep: LockstepConfig = Field(default_factory=LockstepConfig)
    home: HomeConfig = Field(default_factory=HomeConfig)
    network: NetworkConfig = Field(default_factory=NetworkConfig)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    links: LinksConfig = Field(default_factory=LinksConfig)
    """Impairment of every vehicle's channels (``vehicles[i].links`` overrides key by key);
    ``links.gcs`` also impairs what the ground station sends."""
    events: tuple[EventConfig, ...] = ()
    """Scripted camera blackouts, link outages, companion kills and restarts."""
    supervision: SupervisionConfig = Field(default_factory=SupervisionConfig)
    auto_reference: AutoReferenceConfig = Field(default_factory=AutoReferenceConfig)
    """Settings of ``reference_selection: auto`` (hold time, tracks)."""
    offset_course_filter_s: float = Field(default=1.0, ge=0, le=60)
    """``offset_frame: reference_velocity``: the lag of the reference's course that turns
    the offsets, in the companions and in the metrics (``companion/offsets.py``), s."""
    engagement: EngagementConfig = Field(default_factory=EngagementConfig)
    companion: CompanionSettings = Field(default_factory=CompanionSettings)

    @model_validator(mode="before")
    @classmethod
    def _vehicle_links(cls, data: Any) -> Any:
        """Each vehicle's ``links`` over the scenario's, key by key."""
        if not isinstance(data, dict) or not isinstance(data.get("vehicles"), list | tuple):
            return data
        defaults = data.get("links")
        if not isinstance(defaults, dict) or not _valid(LinksConfig, defaults):
            return data  # an error in ``links`` itself is reported at ``links``
        vehicles = []
        for entry in data["vehicles"]:
            if isinstance(entry, dict) and isinstance(entry.get("links", {}), dict):
                links = _merged(defaults, entry.get("links", {}))
                entry = {**entry, "links": links}  # noqa: PLW2901
            # else a vehicle's own ``links`` that is no mapping is refused at its key
            vehicles.append(entry)
        return {**data, "vehicles": tuple(vehicles)}

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        ms = self.dt_s * 1000.0
        if ms < 1.0 - 1e-9 or abs(ms - round(ms)) > 1e-6:
            raise ValueError("dt_s: must be a whole number of milliseconds (lockstep stamps)")
        if self.duration_s < self.dt_s:
            raise ValueError("duration_s: shorter than one step")
        by_sysid: dict[int, int] = {}
        for i, v in enumerate(self.vehicles):
            if v.sysid in by_sysid:
                raise ValueError(f"vehicles[{i}].sysid: {v.sysid} is used twice")
            by_sysid[v.sysid] = i
        for i, v in enumerate(self.vehicles):
            _check_role(i, v, by_sysid, self.path is not None)
        _check_no_cycles(self.vehicles)
        self._check_offset_frames()
        if any(v.role == "follower" for v in self.vehicles):
            check_feedforward(self.controller, self.estimator)
        self._check_ports()
        self._check_events(by_sysid)
        return self

    def _check_offset_frames(self) -> None:
        """``auto`` composes slots by adding offsets: one offset frame for every follower."""
        followers = [(i, v) for i, v in enumerate(self.vehicles) if v.role == "follower"]
        if not any(self.reference_selection(i) == "auto" for i, _ in followers):
            return
        first = followers[0][1].offset_frame
        for i, v in followers:
            if v.offset_frame != first:
                raise ValueError(
                    f"vehicles[{i}].offset_frame: reference_selection auto needs one "
                    f"offset_frame for every follower ({first} and {v.offset_frame} given)"
                )

    def signing(self, index: int) -> SigningConfig | None:
        return self.vehicles[index].signing or self.vehicle_defaults.signing

    def check_signing_keys(self) -> None:
        """Every signing key loads (``ConfigError`` naming the vehicle otherwise), and the
        one ground-station link has one key: every vehicle that signs it, the same."""
        gcs_keys: set[bytes] = set()
        gcs_unsigned = []
        for i, v in enumerate(self.vehicles):
            signing = self.signing(i)
            if signing is None:
                gcs_unsigned.append(v.sysid)
                continue
            try:
                key = signing.load_key()
            except ValueError as exc:
                raise ConfigError(f"{self.name}: vehicles[{i}].signing: {exc}") from None
            if "gcs" in signing.links:
                gcs_keys.add(key)
            else:
                gcs_unsigned.append(v.sysid)
        if len(gcs_keys) > 1 or (gcs_keys and gcs_unsigned):
            raise ConfigError(
                f"{self.name}: signing: the ground-station link is one for every vehicle: "
                "sign it for all of them with one key, or for none"
            )

    def refuse_companion_addresses(self, command: str, where: str) -> None:
        """``formation run`` and ``formation compose`` start companions whose link sends
        from an ephemeral port: a vehicle that takes only a configured address would
        refuse every datagram of theirs (``ConfigError``, one line)."""
        for i, v in enumerate(self.vehicles):
            if v.companion_address is not None:
                raise ConfigError(
                    f"{where}: vehicles[{i}].companion_address: {command} cannot fly it "
                    "(the companions it starts send from an ephemeral port, which that "
                    "link refuses); it is for a companion of your own that sends from "
                    "that fixed address, flown with formation plant"
                )

    def reference_selection(self, index: int) -> ReferenceSelection:
        v = self.vehicles[index]
        return v.reference_selection or self.vehicle_defaults.reference_selection

    def formation_slots(self) -> tuple[FormationSlotConfig, ...]:
        """The designed formation: every UAV's reference and offset."""
        return tuple(
            FormationSlotConfig(
                sysid=v.sysid,
                reference_sysid=v.reference_sysid,
                offset_ned_m=v.offset_ned_m,
                offset_frame=v.offset_frame,
            )
            for v in self.vehicles
        )

    def _check_events(self, by_sysid: dict[int, int]) -> None:
        """Events name existing UAVs; a restart follows a kill of the same companion, and
        a kill finds it alive. An event at or after ``duration_s`` does not happen (a
        shorter trial run of a scenario stays valid)."""
        alive = {v.sysid: v.companion for v in self.vehicles}
        for i, event in sorted(enumerate(self.events), key=lambda e: e[1].t_s):
            where = f"events[{i}]"
            if event.uav not in by_sysid:
                raise ValueError(f"{where}.uav: UAV {event.uav} does not exist")
            if isinstance(event, CompanionKill):
                if not alive[event.uav]:
                    raise ValueError(f"{where}: UAV {event.uav} has no running companion to kill")
                alive[event.uav] = False
            elif isinstance(event, CompanionRestart):
                if alive[event.uav]:
                    raise ValueError(
                        f"{where}: UAV {event.uav}'s companion is running (kill it first)"
                    )
                alive[event.uav] = True

    def link_port(self, index: int) -> int:
        return self.vehicles[index].link_port or self.network.link_base_port + index

    def camera_port(self, index: int) -> int:
        return self.vehicles[index].camera_port or self.network.camera_base_port + index

    def autopilot(self, index: int) -> AutopilotKind:
        return self.vehicles[index].autopilot or self.vehicle_defaults.autopilot

    def tcp_port(self, index: int) -> int | None:
        """The TCP port vehicle ``index`` serves its link on, None if it serves none."""
        v = self.vehicles[index]
        if v.tcp_port is not None:
            return v.tcp_port
        serve = self.network.serve_tcp
        if serve == "all" or (serve == "ardupilot" and self.autopilot(index) == "ardupilot"):
            return self.network.tcp_base_port + self.network.tcp_port_step * index
        return None

    def _check_ports(self) -> None:
        """Every link, camera and TCP port differs from every other, whatever their hosts:
        0.0.0.0 and 127.0.0.1 are one machine, and a bind would fail."""
        used: dict[int, str] = {}
        for i in range(len(self.vehicles)):
            named = [("link", self.link_port(i)), ("camera", self.camera_port(i))]
            tcp = self.tcp_port(i)
            if tcp is not None:
                named.append(("tcp", tcp))
            for name, port in named:
                if port > 65535:
                    raise ValueError(f"vehicles[{i}]: {name} port {port} is beyond 65535")
                if port in used:
                    raise ValueError(f"vehicles[{i}]: {name} port {port} is also the {used[port]}")
                used[port] = f"{name} port of vehicles[{i}]"

    def ports_in_use(self) -> set[int]:
        n = len(self.vehicles)
        tcp = {p for i in range(n) if (p := self.tcp_port(i)) is not None}
        return {self.link_port(i) for i in range(n)} | {self.camera_port(i) for i in range(n)} | tcp

    def index_of(self, sysid: int) -> int:
        for i, v in enumerate(self.vehicles):
            if v.sysid == sysid:
                return i
        raise KeyError(sysid)

    def camera_host(self, index: int) -> str:
        v = self.vehicles[index]
        return v.camera_host or self.network.companion_host.replace("{sysid}", str(v.sysid))

    def limits(self, index: int) -> VehicleLimits:
        return self.vehicles[index].limits or self.vehicle_defaults.limits


def _valid(model: type[Model], data: dict[str, Any]) -> bool:
    try:
        model.model_validate(data)
    except ValidationError:
        return False
    return True


def _check_role(index: int, v: VehicleEntry, by_sysid: dict[int, int], has_path: bool) -> None:
    where = f"vehicles[{index}]"
    if v.role == "leader":
        if v.reference_sysid is not None:
            raise ValueError(f"{where}.reference_sysid: a leader follows the path, not a UAV")
        if not has_path:
            raise ValueError(f"{where}.role: a leader needs the scenario's path")
        return
    if v.reference_sysid is None:
        raise ValueError(f"{where}.reference_sysid: a follower needs a reference UAV")
    if v.reference_sysid == v.sysid:
        raise ValueError(f"{where}.reference_sysid: a UAV cannot follow itself")
    if v.reference_sysid not in by_sysid:
        raise ValueError(f"{where}.reference_sysid: UAV {v.reference_sysid} does not exist")


def _check_no_cycles(vehicles: tuple[VehicleEntry, ...]) -> None:
    reference = {v.sysid: v.reference_sysid for v in vehicles}
    for i, v in enumerate(vehicles):
        seen = [v.sysid]
        current = v.reference_sysid
        while current is not None:
            if current in seen:
                chain = " -> ".join(str(s) for s in [*seen, current])
                raise ValueError(f"vehicles[{i}].reference_sysid: cycle {chain}")
            seen.append(current)
            current = reference[current]


def load_scenario_mapping(path: Path, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A scenario file's mapping, with its ``base:`` file (relative to it) merged under it.

    Mappings merge key by key, recursively; anything else -- lists included --
    replaces the base's value.
    """
    data = load_mapping(path)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: base: expected a file name")
    base_path = (path.parent / base).resolve()
    if base_path in _seen:
        raise ConfigError(f"{path}: base: {base} includes itself")
    return _merged(load_scenario_mapping(base_path, (*_seen, path.resolve())), data)


def _merged(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


OVERRIDE_FLAGS = {"seed": "--seed", "duration_s": "--duration"}
"""Top-level keys the command line may override, and the flags that do."""


def load_scenario(
    path: Path, overrides: dict[str, Any] | None = None, *, keys: bool = True
) -> Scenario:
    """Read and validate a scenario file; ``overrides`` replace top-level keys first.
    ``keys`` False leaves the signing keys unread (a report of a run needs none: its key
    may have moved since)."""
    data = load_scenario_mapping(path)
    data.update(overrides or {})
    given = {key: OVERRIDE_FLAGS.get(key, key) for key in overrides or {}}
    scenario = validate(Scenario, data, str(path), given)
    if keys:
        scenario.check_signing_keys()
    return scenario


def plant_config(scenario: Scenario, gcs: Address | None = None) -> PlantConfig:
    """What the plant process needs."""
    if gcs is not None and gcs.port in scenario.ports_in_use():
        raise ConfigError(
            f"{scenario.name}: ground-station port {gcs.port} is also a vehicle port; "
            "move network.link_base_port"
        )
    defaults = scenario.vehicle_defaults
    vehicles = []
    for i, v in enumerate(scenario.vehicles):
        limits = scenario.limits(i)
        vehicles.append(
            VehicleConfig(
                sysid=v.sysid,
                initial=v.initial,
                a_max_m_s2=limits.a_max_m_s2,
                v_min_m_s=limits.v_min_m_s,
                cruise_speed_m_s=limits.cruise_speed_m_s,
                setpoint_timeout_s=defaults.setpoint_timeout_s,
                link=Address(host=scenario.network.host, port=scenario.link_port(i)),
                camera_to=Address(host=scenario.camera_host(i), port=scenario.camera_port(i)),
                expects_companion=v.companion,
                links=v.links,
                autopilot=scenario.autopilot(i),
                ardupilot=defaults.ardupilot,
                px4=defaults.px4,
                tcp=None
                if (tcp := scenario.tcp_port(i)) is None
                else Address(host=scenario.network.host, port=tcp),
                signing=scenario.signing(i),
                companion_address=v.companion_address,
            )
        )
    return PlantConfig(
        name=scenario.name,
        dt_s=scenario.dt_s,
        duration_s=scenario.duration_s,
        seed=scenario.seed,
        vehicles=tuple(vehicles),
        camera=scenario.camera,
        start=scenario.start,
        telemetry=scenario.telemetry,
        lockstep=scenario.lockstep,
        home=scenario.home,
        gcs=gcs,
        gcs_inbound=scenario.links.gcs,
        events=scenario.events,
    )


def companion_config(scenario: Scenario, sysid: int, lockstep: bool) -> CompanionConfig:
    """What the companion of UAV ``sysid`` needs."""
    try:
        index = scenario.index_of(sysid)
    except KeyError:
        raise ConfigError(f"{scenario.name}: no UAV with sysid {sysid}") from None
    v = scenario.vehicles[index]
    return CompanionConfig(
        sysid=v.sysid,
        role=v.role,
        reference_sysid=v.reference_sysid,
        offset_ned_m=v.offset_ned_m,
        offset_frame=v.offset_frame,
        reference_selection=scenario.reference_selection(index),
        formation=scenario.formation_slots()
        if scenario.reference_selection(index) == "auto"
        else (),
        auto_reference=scenario.auto_reference,
        offset_course_filter_s=scenario.offset_course_filter_s,
        signing=scenario.signing(index),
        path=scenario.path if v.role == "leader" else None,
        control_period_s=scenario.dt_s,
        lockstep=lockstep,
        engage=True,
        engagement=scenario.engagement,
        limits=scenario.limits(index),
        controller=scenario.controller,
        estimator=scenario.estimator,
        network=CompanionNetwork(
            autopilot=Address(host=scenario.network.host, port=scenario.link_port(index)),
            camera_listen=Address(
                host=scenario.camera_host(index), port=scenario.camera_port(index)
            ),
        ),
        autopilot=scenario.companion.autopilot or scenario.autopilot(index),
        ardupilot=scenario.companion.ardupilot,
        px4=scenario.companion.px4,
        own_state_source=scenario.companion.own_state_source,
        path_time_origin=scenario.companion.path_time_origin,
        home=scenario.home,
    )
