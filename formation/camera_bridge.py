"""The formation's camera for fleets the plant does not simulate: telemetry in, camera packets out.

Pure: datagrams from each vehicle link (``receive``) and timer calls
(``handle_timer``) with the runner's clock ``now_s`` in, datagrams out
(``take_outgoing``); no socket, no clock. The camera model itself is the
plant's (``sitl_plant.camera.camera_frame``, the scenario's ``camera:``
section, one ``numpy.random.Generator`` seeded like the plant's), so with
the same states and seed the detections are the plant's.

State of each vehicle. Position and velocity come from GLOBAL_POSITION_INT
(lat/lon 1e-7 deg, alt mm AMSL, vx/vy/vz cm/s) converted to NED around the
scenario's ``home`` (``mavlink_dialect.geodesy``): separate SITL instances
have separate local origins, the geodetic position is common to all. The
camera frame is ATTITUDE's yaw and pitch (the body frame: a camera is
mounted on the airframe; roll is left out: the plant's model is
roll-stabilised, and its emulated autopilots' bank is ATTITUDE's roll). The
plant's ATTITUDE is its velocity frame -- yaw = course chi, pitch =
flight-path angle gamma, exactly, to float32 -- so the geometry is the
plant camera's; course and flight-path angle taken from the quantised
velocity (cm/s) would be off by ~0.01 rad at 1.5 m/s and undefined at
rest, where the paper's cases start. Positions are resolved to ~1 cm by
GLOBAL_POSITION_INT's integers; that is all the two cameras differ by.
Where every vehicle's local origin is the scenario's ``home`` -- this
plant's vehicles -- ``position="local"`` takes LOCAL_POSITION_NED instead
(float32: the plant camera's geometry to ~1e-6 m), asked for in its place.

Time bases:

* ``shared`` (default): every vehicle's ``time_boot_ms`` is one clock, as
  with this project's plant, also in lockstep where wall time means
  nothing. Frames are delivered at the plant's frame times -- the first
  scenario step at or after each multiple of 1 / ``rate_hz`` -- and a frame
  delivered at T describes the world at max(0, T - latency_s). It is
  computed as soon as every awaited vehicle has reported position and
  attitude stamped >= T, from each one's history interpolated at the image
  time (positions by cubic Hermite through the velocities, angles linearly),
  and is sent at once; ``time_usec`` is the image time on that clock. Frames
  fallen behind by more than the history keeps (``HISTORY_S``) are skipped,
  counted. One clock is the premise: a vehicle whose clock jumps back (a
  reboot) holds every frame until its clock is back where the frames are.
* ``wall``: separate real-time instances, each with its own boot clock.
  Frames are due every 1 / ``rate_hz`` of the runner's clock. Each
  vehicle's clock offset is the minimum, over its recent reports, of
  arrival time minus ``time_boot_ms`` (the report that travelled fastest);
  its state is interpolated, or extrapolated from its last reports (position
  by velocity, angles along the last two), at the image time
  ``now - latency_s`` on its own clock, and each observer's packets are
  stamped on its own ``time_boot_ms`` clock. One-way reports cannot tell a
  clock offset from a transport delay: the offset holds the fastest
  report's delay, so each vehicle is taken that much before ``now -
  latency_s`` (its stamp says so, and the companion pairs it with its own
  telemetry of that stamp); vehicles on links of different delays are
  taken at instants that far apart (loopback: well under a millisecond).

Against this project's plant in lockstep (its own camera off): the plant
sends a step's telemetry to the companions and to this camera at once, so
the frame of a step reaches a companion after that step's telemetry, not
before it as the plant's own camera's does; the companion keeps it until
telemetry covers its image time and uses it at the next step (one step
more of latency). Whether it is there before the next step's telemetry
depends on the scheduler: such runs are close to, not byte for byte, the
plant-camera run (case 1, 20 s: formation RMS over the last 10 s 0.035-0.036
m against 0.0345 m; tests/test_camera_process.py).

The scenario's camera blackouts (``events:``) blind an observer at the steps
the plant's camera would be blind, in the shared time base (in the wall one
simulation time means nothing). Not mirrored: the camera channel's
impairment (``links``), which is the plant's link model.

Awaited vehicles: those heard from (both messages) whose last report
arrived within ``STALE_S`` of the runner's clock; a silent one is left out
of the frames -- neither seen nor seeing -- until it reports again, so one
dead link does not stop every camera. The first frame waits for every
vehicle, or ``STALE_S`` after the first report for those that have reported
by then; it is the first frame time at or after their first reports.

Requests: once a vehicle is heard, it is asked with
MAV_CMD_SET_MESSAGE_INTERVAL for its position message, then ATTITUDE, at the
camera rate, each retried every ``REQUEST_RETRY_S`` until acknowledged (one
at a time: COMMAND_ACK does not say which message it was for). A HEARTBEAT
(MAV_TYPE_CAMERA) goes to every vehicle once a second, from the vehicle's
system id and the camera component, as from a camera on board -- on the
links that need it (``speak_first``: udpout) from the start, on the others
only once the vehicle has spoken: this plant takes whatever arrives on a
vehicle's link for its companion's first word, and must not start a
lockstep flight before the companion itself is there. Only acknowledgements
addressed to the camera component count (a companion may ask for intervals
on the same link).

Refused telemetry (positions and attitudes; other messages from elsewhere are
ignored) is counted by reason and dropped: an unknown system id,
a known one on another link, another component than the autopilot, values
out of range or not finite, no GPS fix (lat = lon = 0), a stamp older than
the last one (a boot clock that jumps back by more than ``REBOOT_BACKWARDS_S``
is a reboot: the vehicle's history starts again).
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from companion.own_state import hermite_position
from formation.scenario import Scenario
from mavlink_dialect.codec import MavCodec, MavMessage
from mavlink_dialect.config_base import HomeConfig
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.geodesy import geodetic_to_ned
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID, CAMERA_COMPONENT_ID
from mavlink_dialect.signing_keys import link_signing
from sitl_plant.camera import camera_frame
from sitl_plant.events import EventSchedule

TimeBase = Literal["shared", "wall"]

REQUEST_RETRY_S = 0.5
HEARTBEAT_PERIOD_S = 1.0
STALE_S = 1.0
"""A vehicle whose last report is older than this (runner's clock) is not awaited."""
OFFSET_SAMPLES = 200
"""Reports the wall time base's clock offset is the minimum over."""
HISTORY_S = 2.0
"""How much of each vehicle's past is kept (the image time is latency_s back)."""
MAX_EXTRAPOLATION_S = 0.5
REBOOT_BACKWARDS_S = 1.0
MAX_CATCH_UP_FRAMES = 1000
"""Shared time base: frames computed in one call at most (later ones wait for the next)."""
PositionSource = Literal["global", "local"]
_POSITION_MESSAGE = {"global": "GLOBAL_POSITION_INT", "local": "LOCAL_POSITION_NED"}
_POSITION_ID = {
    "global": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "local": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
}


@dataclass(frozen=True, slots=True)
class ToVehicle:
    """A datagram for a vehicle link (its URL as given)."""

    link: str
    sysid: int
    data: bytes


@dataclass(frozen=True, slots=True)
class ToCompanion:
    """The camera packets of one frame for one observer's companion."""

    observer_sysid: int
    host: str
    port: int
    data: bytes


@dataclass(frozen=True, slots=True)
class _Position:
    time_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class _Attitude:
    time_s: float
    pitch_rad: float
    yaw_rad: float


@dataclass
class _Track:
    """What one vehicle has reported, on its own boot clock (seconds)."""

    sysid: int
    index: int
    link: str
    positions: deque[_Position] = field(default_factory=deque)
    attitudes: deque[_Attitude] = field(default_factory=deque)
    offsets_s: deque[float] = field(default_factory=lambda: deque(maxlen=OFFSET_SAMPLES))
    first_time_s: float | None = None
    heard: bool = False
    """Its autopilot has said anything (the interval requests start then)."""
    last_report_now_s: float | None = None
    """When its last position or attitude arrived (runner's clock)."""
    trimmed: bool = False
    """Reports older than ``HISTORY_S`` have been dropped."""
    requested: int = 0
    """Streams whose interval was acknowledged (``CameraBridge.streams``, in order)."""
    next_request_now_s: float = 0.0

    @property
    def reported_s(self) -> float | None:
        """The stamp both streams have reached."""
        if not self.positions or not self.attitudes:
            return None
        return min(self.positions[-1].time_s, self.attitudes[-1].time_s)

    @property
    def offset_s(self) -> float | None:
        return min(self.offsets_s) if self.offsets_s else None

    @property
    def forgotten_before_s(self) -> float:
        """Before this stamp its states are gone from the history (-inf: none yet are)."""
        if not self.trimmed:
            return -math.inf
        return max(self.positions[0].time_s, self.attitudes[0].time_s)

    def reset(self) -> None:
        self.trimmed = False
        self.positions.clear()
        self.attitudes.clear()
        self.offsets_s.clear()
        self.first_time_s = None

    def state_at(self, time_s: float) -> tuple[float, float, float, float, float, float]:
        """(x, y, z, v, chi, gamma) at ``time_s``: the camera model's state row."""
        pos, vel = _position_at(self.positions, time_s)
        pitch, yaw = _attitude_at(self.attitudes, time_s)
        return (*pos, math.sqrt(sum(c * c for c in vel)), yaw, pitch)


class CameraBridge:
    """Telemetry of a fleet in, the scenario's camera packets out."""

    def __init__(
        self,
        scenario: Scenario,
        links: dict[int, str],
        time_base: TimeBase = "shared",
        seed: int | None = None,
        speak_first: frozenset[str] = frozenset(),
        position: PositionSource = "global",
        signing_keys: Mapping[int, bytes] | None = None,
        signing_timestamp0: int = 0,
    ) -> None:
        """``links``: each observed vehicle's system id -> the link it reports on;
        ``speak_first``: the links whose vehicles get heartbeats before they are heard;
        ``position``: positions from GLOBAL_POSITION_INT, or LOCAL_POSITION_NED;
        ``signing_keys``: by system id, the keys of the vehicles whose scenario
        ``signing`` covers the camera channel (their companions take signed camera
        packets only); ``signing_timestamp0``: the signing clock at start (the wall
        clock's, 10 us since 2015)."""
        self.speak_first = speak_first
        self.position_message = _POSITION_MESSAGE[position]
        self.streams = (_POSITION_ID[position], mavlink.MAVLINK_MSG_ID_ATTITUDE)
        telemetry = (self.position_message, "ATTITUDE")
        self.telemetry_types = telemetry
        self.accepted_types = (*telemetry, "COMMAND_ACK", "HEARTBEAT")
        self.scenario = scenario
        self.camera = scenario.camera
        self.time_base: TimeBase = time_base
        self.rng = np.random.default_rng(scenario.seed if seed is None else seed)
        self.tracks: dict[int, _Track] = {}
        for sysid, link in links.items():
            try:
                index = scenario.index_of(sysid)
            except KeyError:
                raise ValueError(
                    f"vehicle {sysid}: no UAV with that sysid in the scenario"
                ) from None
            self.tracks[sysid] = _Track(sysid, index, link)
        self.ordered = sorted(self.tracks.values(), key=lambda t: t.index)
        self.decoders = {link: MavCodec(0, 0) for link in sorted(set(links.values()))}
        self.link_codecs = {s: MavCodec(s, CAMERA_COMPONENT_ID) for s in self.tracks}
        keys = signing_keys or {}
        self.camera_codecs = {
            s: MavCodec(
                s,
                CAMERA_COMPONENT_ID,
                link_signing(scenario.signing(t.index), keys.get(s), "camera", signing_timestamp0),
            )
            for s, t in self.tracks.items()
        }
        self.addresses = {
            s: (scenario.camera_host(t.index), scenario.camera_port(t.index))
            for s, t in self.tracks.items()
        }
        sysids = [v.sysid for v in scenario.vehicles]
        self.schedule = EventSchedule(scenario.events, sysids, scenario.dt_s)
        self.frame_index = 0
        self.first_frame_step: int | None = None
        """Shared time base: the step of the first frame (once every vehicle reported)."""
        self.next_step: int | None = None
        """Shared time base: the step of the next frame (None until the first reports)."""
        self.next_frame_now_s: float | None = None
        """Wall time base: when the next frame is due on the runner's clock."""
        self.next_heartbeat_now_s = 0.0
        self.first_report_now_s = math.inf
        self.counters: Counter[str] = Counter()
        self.refused: Counter[str] = Counter()
        self.detections: Counter[str] = Counter()
        self.outgoing: list[ToVehicle | ToCompanion] = []

    # -- input --------------------------------------------------------------------

    def receive(self, link: str, data: bytes, now_s: float) -> None:
        """A datagram (or, on a byte stream, whole frames) from ``link``."""
        decoded = self.decoders[link].decode(data)
        for error in decoded.errors:
            self.counters[f"decode_error_{error.kind.value}"] += 1
        for msg in decoded.messages:
            self._message(link, msg, now_s)
        if self.time_base == "shared":
            self._frames_shared(now_s)

    def _message(self, link: str, msg: MavMessage, now_s: float) -> None:
        msg_type = msg.get_type()
        if msg_type not in self.accepted_types:
            return
        track = self.tracks.get(msg.get_srcSystem())
        if track is None:
            reason = "unknown_sysid"
        elif track.link != link:
            reason = "wrong_link"
        elif msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
            reason = "not_autopilot"
        else:
            reason = ""
        if reason or track is None:
            if msg_type in self.telemetry_types:
                self.refused[reason] += 1
            return
        if not track.heard:
            track.heard = True
            track.next_request_now_s = now_s
        if msg_type == "COMMAND_ACK":
            self._ack(track, msg)
            return
        if msg_type == "HEARTBEAT":
            return
        sample: _Position | _Attitude | str
        if msg_type == "ATTITUDE":
            sample = _attitude(msg)
        elif msg_type == "GLOBAL_POSITION_INT":
            sample = _global_position(msg, self.scenario.home)
        else:
            sample = _local_position(msg)
        if isinstance(sample, str):
            self.refused[sample] += 1
            return
        history: deque[_Position] | deque[_Attitude]
        history = track.positions if isinstance(sample, _Position) else track.attitudes
        if history and sample.time_s <= history[-1].time_s:
            if sample.time_s < history[-1].time_s - REBOOT_BACKWARDS_S:
                track.reset()
                self.counters["vehicle_clock_resets"] += 1
            else:
                self.refused[
                    "duplicate" if sample.time_s == history[-1].time_s else "out_of_order"
                ] += 1
                return
        history.append(sample)  # type: ignore[arg-type]
        while history[0].time_s < sample.time_s - HISTORY_S and len(history) > 2:
            history.popleft()
            track.trimmed = True
        track.offsets_s.append(now_s - sample.time_s)
        if track.first_time_s is None and track.reported_s is not None:
            track.first_time_s = track.reported_s
        track.last_report_now_s = now_s
        if self.first_report_now_s == math.inf:
            self.first_report_now_s = now_s

    def _ack(self, track: _Track, msg: MavMessage) -> None:
        for_us = int(msg.target_system) in (0, track.sysid) and int(msg.target_component) in (
            0,
            CAMERA_COMPONENT_ID,
        )  # not the companion's: it may ask for intervals on the same link
        if (
            not for_us
            or int(msg.command) != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            or track.requested >= len(self.streams)
        ):
            return
        if int(msg.result) == mavlink.MAV_RESULT_ACCEPTED:
            self.counters["intervals_accepted"] += 1
        else:
            self.counters[f"intervals_refused_result_{int(msg.result)}"] += 1
        track.requested += 1
        track.next_request_now_s = 0.0  # the next stream at once

    # -- timers -------------------------------------------------------------------

    def next_timer(self) -> float:
        """The runner's time at which ``handle_timer`` has something to do."""
        due = [self.next_heartbeat_now_s]
        due += [
            t.next_request_now_s
            for t in self.ordered
            if t.heard and t.requested < len(self.streams)
        ]
        if self.time_base == "wall" and self.next_frame_now_s is not None:
            due.append(self.next_frame_now_s)
        return min(due)

    def handle_timer(self, now_s: float) -> None:
        if now_s >= self.next_heartbeat_now_s:
            self.next_heartbeat_now_s = now_s + HEARTBEAT_PERIOD_S
            for track in self.ordered:
                if track.heard or track.link in self.speak_first:
                    self._to_vehicle(track, _heartbeat())
        for track in self.ordered:
            if (
                track.heard
                and track.requested < len(self.streams)
                and now_s >= track.next_request_now_s
            ):
                track.next_request_now_s = now_s + REQUEST_RETRY_S
                self._to_vehicle(track, self._interval_request(track))
                self.counters["interval_requests"] += 1
        if self.time_base == "wall":
            self._frames_wall(now_s)
        else:
            self._frames_shared(now_s)

    def _interval_request(self, track: _Track) -> MavMessage:
        interval_us = 1e6 / self.camera.rate_hz
        return mavlink.MAVLink_command_long_message(
            track.sysid,
            AUTOPILOT_COMPONENT_ID,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            float(self.streams[track.requested]),
            interval_us,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )

    def _to_vehicle(self, track: _Track, msg: MavMessage) -> None:
        data = self.link_codecs[track.sysid].encode(msg)
        self.outgoing.append(ToVehicle(track.link, track.sysid, data))

    def take_outgoing(self) -> list[ToVehicle | ToCompanion]:
        out, self.outgoing = self.outgoing, []
        return out

    # -- frames -------------------------------------------------------------------

    def _awaited(self, now_s: float) -> list[_Track]:
        out = []
        for track in self.ordered:
            last = track.last_report_now_s
            if track.reported_s is not None and last is not None and now_s - last <= STALE_S:
                out.append(track)
        return out

    def _frames_shared(self, now_s: float) -> None:
        awaited = self._awaited(now_s)
        if not awaited:
            return
        dt = self.scenario.dt_s
        if self.next_step is None:
            if len(awaited) < len(self.ordered) and now_s - self.first_report_now_s < STALE_S:
                return  # the others may be on their way
            start = max(t.first_time_s or 0.0 for t in awaited)
            self.next_step = self._frame_step_from(math.ceil(start / dt - 1e-9))
            self.first_frame_step = self.next_step
        for _ in range(MAX_CATCH_UP_FRAMES):
            delivery_s = self.next_step * dt
            if any((t.reported_s or 0.0) < delivery_s - 1e-9 for t in awaited):
                return
            image_s = max(0.0, delivery_s - self.camera.latency_s)
            if any(image_s < t.forgotten_before_s for t in awaited):
                # Fallen further behind than the history reaches (a start that waited
                # long for a vehicle): no state to show, not a made-up one.
                self.counters["frames_skipped_no_history"] += 1
            else:
                rows = [t.state_at(image_s) for t in awaited]
                self._emit(awaited, rows, [image_s] * len(awaited), self.next_step)
            self.next_step = self._frame_step_from(self.next_step + 1)

    def _frame_step_from(self, step: int) -> int:
        """The first step >= ``step`` at which the plant delivers a camera frame."""
        rate = self.camera.rate_hz * self.scenario.dt_s
        while not _camera_due(step, rate):
            step += 1
        return step

    def _frames_wall(self, now_s: float) -> None:
        period = 1.0 / self.camera.rate_hz
        if self.next_frame_now_s is None:
            self.next_frame_now_s = math.ceil(now_s / period) * period
        if now_s < self.next_frame_now_s:
            return
        behind = math.floor((now_s - self.next_frame_now_s) / period)
        if behind > 0:
            self.counters["frames_skipped_late"] += behind
        delivery_s = self.next_frame_now_s + behind * period
        self.next_frame_now_s = delivery_s + period
        image_now_s = delivery_s - self.camera.latency_s
        seen, rows, stamps = [], [], []
        for track in self._awaited(now_s):
            offset = track.offset_s
            if offset is None:
                continue
            vehicle_s = image_now_s - offset
            if vehicle_s - (track.reported_s or 0.0) > MAX_EXTRAPOLATION_S:
                continue
            seen.append(track)
            rows.append(track.state_at(vehicle_s))
            stamps.append(max(0.0, vehicle_s))
        if seen:
            self._emit(seen, rows, stamps)

    def _emit(
        self,
        tracks: list[_Track],
        rows: list[tuple[float, float, float, float, float, float]],
        image_times_s: list[float],
        step: int | None = None,
    ) -> None:
        """One frame; ``step``: the scenario step it is delivered at (its blackouts apply)."""
        states = np.array(rows, dtype=np.float64)
        found, counts = camera_frame(states, self.camera, self.rng)
        self.counters["frames"] += 1
        self.detections["detected"] += counts.detected
        self.detections["outside_fov"] += counts.outside_fov
        self.detections["occluded"] += counts.occluded
        self.detections["outside_range"] += counts.outside_range
        self.detections["dropped"] += counts.dropped
        n, m = len(self.ordered), len(tracks)
        self.detections["not_reporting"] += n * (n - 1) - m * (m - 1)
        frames: dict[int, list[bytes]] = {}
        camera = self.camera
        blind_step = step if self.schedule.blackouts else None
        for d in found:
            observer, detected = tracks[d.observer], tracks[d.detected]
            if blind_step is not None and self.schedule.blind(observer.index, blind_step):
                self.detections["blackout"] += 1
                continue
            frame = self.camera_codecs[observer.sysid].encode_fields(
                mavlink.MAVLINK_MSG_ID_CAMERA_RELATIVE_BEARING,
                round(image_times_s[d.observer] * 1e6),
                self.frame_index,
                observer.sysid,
                detected.sysid,
                d.range_m,
                d.azimuth_rad,
                d.elevation_rad,
                camera.range_sigma_m,
                camera.angle_sigma_rad,
                mavlink.FORMATION_CAMERA_FLAGS_DETECTED,
            )
            frames.setdefault(observer.sysid, []).append(frame)
        for sysid, observer_frames in frames.items():
            host, port = self.addresses[sysid]
            self.outgoing.append(ToCompanion(sysid, host, port, b"".join(observer_frames)))
        self.frame_index += 1

    # -- records ------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        vehicles = {}
        for t in self.ordered:
            vehicles[str(t.sysid)] = {
                "link": t.link,
                "last_position_time_boot_ms": None
                if not t.positions
                else round(t.positions[-1].time_s * 1000),
                "last_attitude_time_boot_ms": None
                if not t.attitudes
                else round(t.attitudes[-1].time_s * 1000),
                "clock_offset_s": t.offset_s,
                "intervals_acknowledged": t.requested,
            }
        return {
            "time_base": self.time_base,
            "frames": self.counters["frames"],
            "frame_index": self.frame_index,
            "first_frame_step": self.first_frame_step,
            "detections": dict(sorted(self.detections.items())),
            "telemetry_refused": dict(sorted(self.refused.items())),
            "counters": dict(sorted(self.counters.items())),
            "vehicles": vehicles,
        }


def _camera_due(step: int, frames_per_step: float) -> bool:
    """The plant's rule (sitl_plant/core.py ``_camera_due``)."""
    return step == 0 or math.floor(step * frames_per_step + 1e-9) > math.floor(
        (step - 1) * frames_per_step + 1e-9
    )


def _heartbeat() -> MavMessage:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )


def _global_position(msg: MavMessage, home: HomeConfig) -> _Position | str:
    """A GLOBAL_POSITION_INT in the formation's NED frame, or why it is refused."""
    lat, lon = int(msg.lat) * 1e-7, int(msg.lon) * 1e-7
    if lat == 0 and lon == 0:
        return "no_fix"
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        return "out_of_range"
    pos = geodetic_to_ned(lat, lon, int(msg.alt) * 1e-3, home.lat_deg, home.lon_deg, home.alt_m)
    vel = (int(msg.vx) * 0.01, int(msg.vy) * 0.01, int(msg.vz) * 0.01)
    return _Position(int(msg.time_boot_ms) * 1e-3, pos, vel)


def _local_position(msg: MavMessage) -> _Position | str:
    """A LOCAL_POSITION_NED, taken to be in the formation's NED frame, or why it is refused."""
    values = tuple(float(v) for v in (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
    if not all(math.isfinite(v) for v in values):
        return "not_finite"
    x, y, z, vx, vy, vz = values
    return _Position(int(msg.time_boot_ms) * 1e-3, (x, y, z), (vx, vy, vz))


def _attitude(msg: MavMessage) -> _Attitude | str:
    values = (msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
    floats = tuple(float(v) for v in values)
    if not all(math.isfinite(v) for v in floats):
        return "not_finite"
    roll, pitch, yaw = floats[:3]
    if abs(pitch) > math.pi / 2 + 1e-6 or abs(roll) > math.pi + 1e-6 or abs(yaw) > math.tau:
        return "out_of_range"
    return _Attitude(int(msg.time_boot_ms) * 1e-3, pitch, yaw)


def _position_at(
    history: deque[_Position], time_s: float
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Position and velocity at ``time_s``: cubic Hermite between reports, the first one
    before them, the last one moved on by its velocity after them."""
    first, last = history[0], history[-1]
    if time_s <= first.time_s:
        return first.pos_ned_m, first.vel_ned_m_s
    if time_s >= last.time_s:
        dt = time_s - last.time_s
        p, v = last.pos_ned_m, last.vel_ned_m_s
        return (p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt), v
    k = len(history) - 1
    while history[k - 1].time_s > time_s:
        k -= 1
    a, b = history[k - 1], history[k]
    pos, u = hermite_position(
        a.time_s, a.pos_ned_m, a.vel_ned_m_s, b.time_s, b.pos_ned_m, b.vel_ned_m_s, time_s
    )
    vel = tuple(va + u * (vb - va) for va, vb in zip(a.vel_ned_m_s, b.vel_ned_m_s, strict=True))
    return pos, (vel[0], vel[1], vel[2])


def _attitude_at(history: deque[_Attitude], time_s: float) -> tuple[float, float]:
    """(pitch, yaw) at ``time_s``: linear through the two reports around it (yaw the
    short way round) or, after them, on along the last two; the first one before them.
    (The last two reports rather than ATTITUDE's body rates: whether those are in a
    banked frame depends on who sends them -- this plant's are its velocity frame's.)"""
    first = history[0]
    if time_s <= first.time_s or len(history) == 1:
        return first.pitch_rad, first.yaw_rad
    k = len(history) - 1
    while k > 1 and history[k - 1].time_s > time_s:
        k -= 1
    a, b = history[k - 1], history[k]
    u = (time_s - a.time_s) / (b.time_s - a.time_s)
    turn = math.remainder(b.yaw_rad - a.yaw_rad, math.tau)
    return a.pitch_rad + u * (b.pitch_rad - a.pitch_rad), a.yaw_rad + u * turn
