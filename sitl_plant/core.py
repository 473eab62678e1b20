"""The plant as one state machine without I/O: datagrams in, datagrams out, one step at a time.

``PlantCore`` owns the fleet's true state, the cameras, every vehicle
endpoint and every link's codec. The runner feeds it received datagrams
(``receive_link``, ``receive_gcs``), sends what ``take_outgoing`` returns,
and calls ``step`` when its clock says so; in lockstep it asks
``lockstep_pending`` which vehicles still owe the current step a setpoint.
Simulation time is ``step_index * dt``; the core never reads a clock.

Within a step: the setpoint-loss failsafe is checked at t_k, the inputs of
every vehicle are fixed (zero-order hold), the fleet is integrated to
t_{k+1}, and then the camera frames and telemetry of t_{k+1} are emitted --
camera datagrams first, so that in lockstep a companion has the frame of a
step before the telemetry that asks it for its setpoint.

Routing, as a MAVLink router between the companion links and the
ground-station link: what a companion sends that is not addressed to its own
autopilot is forwarded to the ground station unchanged, and what the ground
station addresses to a companion (component 191, or 0) is forwarded to it.

Links and events. Every datagram crosses its channel's impairment model
(``link_layer``) in simulation time: what the plant sends is handed to it
when sent and goes out at the first step at or after its delivery time; what
a companion or the station sends is taken when it arrives and handled at
the step it is delivered (delays are quantised to the step). Scripted
events (``events``) blind a camera or cut a channel for an interval, and a
companion dies or starts again at its step: the core then drops what the
dead companion sends, stops waiting for it, and announces the process event
for the runner of ``formation run`` to carry out (``take_process_events``).
Before the first step nothing is impaired: simulation time has not started;
nor is what a companion sends before its first lockstep answer (its
introductions, on its own clock: a run repeats only if no wall-clock datagram
draws from a link's random stream).

Records -- the truth rows, every valid frame sent or received stamped with
simulation time, and counters -- are accumulated for the runner to write.
"""

from __future__ import annotations

import enum
import math
import struct
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mavlink_dialect.codec import MavCodec, MavMessage, Signing
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import (
    AUTOPILOT_COMPONENT_ID,
    CAMERA_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
)
from mavlink_dialect.signing_keys import (
    LINK_IDS,
    SIGNING_EPOCH_UNIX_US,
    SigningLink,
    link_signing,
    signing_timestamp,
)
from mavlink_dialect.telemetry import local_position_ned_fields, time_boot_ms
from sitl_plant.camera import camera_frame
from sitl_plant.config import PlantConfig
from sitl_plant.dynamics import rk4_step
from sitl_plant.events import EventSchedule, ProcessEvent
from sitl_plant.history import StateHistory
from sitl_plant.impairment import LinkImpairment
from sitl_plant.link_layer import GCS_INBOUND, AnswerPredictor, LinkLayer
from sitl_plant.links import Link
from sitl_plant.telemetry_messages import Kinematics
from sitl_plant.vehicle import Vehicle

_STAMP = struct.Struct(">Q")
NOT_COMPANION_COMPONENTS = (AUTOPILOT_COMPONENT_ID, CAMERA_COMPONENT_ID)
MSG_ID_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_ID_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_ID_CAMERA_RELATIVE_BEARING = mavlink.MAVLINK_MSG_ID_CAMERA_RELATIVE_BEARING
MSG_ID_SET_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
LOCKSTEP_ANSWERS = (
    MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
)
"""What a lockstep companion answers a step with, stamped with its time_boot_ms: a
setpoint (generic, px4) or an attitude target (ardupilot), whatever the vehicle makes of it."""
TRUTH_COLUMNS = (
    "t_s",
    "sysid",
    "x_m",
    "y_m",
    "z_m",
    "v_m_s",
    "chi_rad",
    "gamma_rad",
    "a_x_m_s2",
    "a_y_m_s2",
    "a_z_m_s2",
    "mode",
    "armed",
)
"""Columns of the truth trace: the state at t_s and the input applied from t_s to t_s + dt."""


class Channel(enum.Enum):
    """Where an outgoing datagram goes; the runner maps channels to sockets."""

    LINK = "link"
    """Vehicle ``index``'s companion link (to the address its companion sends from)."""
    CAMERA = "camera"
    """Vehicle ``index``'s camera stream (to its configured camera address)."""
    GCS = "gcs"
    """The ground-station link (``index``: the vehicle whose traffic it is)."""


_LINK_OF = {Channel.LINK: "downlink", Channel.CAMERA: "camera", Channel.GCS: "gcs"}
"""The impaired channel (``sitl_plant.events.LinkName``) of each outgoing channel."""


@dataclass(frozen=True, slots=True)
class Datagram:
    channel: Channel
    index: int
    data: bytes


class PlantCore:
    """The simulated world and its autopilots."""

    def __init__(
        self,
        config: PlantConfig,
        boot_unix_us: int = 0,
        signing_keys: Mapping[int, bytes] | None = None,
        signing_clock_us: Callable[[], int] | None = None,
    ) -> None:
        """``signing_keys``: by vehicle index, the keys of the vehicles whose
        ``signing`` is set (the runner loads them; the core reads no file).
        ``signing_clock_us``: the wall clock (unix us) its signing timestamps follow, as
        companions' and ground stations' do; None: simulation time from
        ``boot_unix_us`` (the in-memory formation)."""
        self.config = config
        self.dt_s = config.dt_s
        self.boot_unix_us = boot_unix_us
        """Wall-clock time of simulation time 0 (only SYSTEM_TIME reports it)."""
        self.vehicles = [Vehicle(i, v, config, boot_unix_us) for i, v in enumerate(config.vehicles)]
        n = len(self.vehicles)
        self.state = np.array([v.initial.state for v in config.vehicles], dtype=np.float64)
        self.v_min_m_s = np.array([v.v_min_m_s for v in config.vehicles], dtype=np.float64)
        self.applied = np.zeros((n, 3))
        self.step_index = 0
        self.rng = np.random.default_rng(config.seed)
        self.history = StateHistory(self.dt_s, config.camera.latency_s)
        self.history.push(0, self.state)
        keys = signing_keys or {}
        t0 = signing_timestamp(
            signing_clock_us() if signing_clock_us else boot_unix_us or SIGNING_EPOCH_UNIX_US
        )

        vehicle_sysids = frozenset(v.sysid for v in config.vehicles)

        def signing(index: int, link: SigningLink) -> Signing | None:
            # On the ground-station channel no vehicle's frame ever comes in.
            refused = vehicle_sysids if link == "gcs" else frozenset()
            return link_signing(config.vehicles[index].signing, keys.get(index), link, t0, refused)

        self.link_codecs = [
            MavCodec(v.sysid, AUTOPILOT_COMPONENT_ID, signing(v.index, "companion"))
            for v in self.vehicles
        ]
        self.camera_codecs = [
            MavCodec(v.sysid, CAMERA_COMPONENT_ID, signing(v.index, "camera"))
            for v in self.vehicles
        ]
        self.gcs_codecs = [
            MavCodec(v.sysid, AUTOPILOT_COMPONENT_ID, signing(v.index, "gcs"))
            for v in self.vehicles
        ]
        # One ground-station link for every vehicle: signed when theirs are (one key,
        # the scenario checks).
        gcs_signed = [i for i in range(n) if signing(i, "gcs") is not None]
        self.gcs_decoder = MavCodec(0, 0, signing(gcs_signed[0], "gcs") if gcs_signed else None)
        self._signing_clock_us = signing_clock_us
        self.gcs_enabled = config.gcs is not None
        self.by_sysid = {v.sysid: v for v in self.vehicles}
        self._sysids = [v.sysid for v in self.vehicles]
        self.peer_heard = [False] * n
        """A vehicle's companion (a message from the vehicle's own system id) was heard:
        the lockstep waits for it and it is owed every step's answer."""
        self.link_open = [False] * n
        """Someone (the companion, or a tool on the link's TCP endpoint) was heard on the
        vehicle's link: its telemetry streams there, as an autopilot's serial port does."""
        self.owed: list[set[int]] = [set() for _ in range(n)]
        """Lockstep: setpoint stamps each companion owes the current step."""
        self.missed: set[int] = set()
        self.schedule = EventSchedule(config.events, [v.sysid for v in self.vehicles], self.dt_s)
        self.links = LinkLayer(config, self.schedule)
        self.predictors = [AnswerPredictor(v.sysid) for v in self.vehicles]
        self.arrival_codecs = [
            MavCodec(v.sysid, AUTOPILOT_COMPONENT_ID, signing(v.index, "companion"))
            for v in self.vehicles
        ]
        self._signed_codecs = [
            c
            for c in (
                *self.link_codecs,
                *self.arrival_codecs,
                *self.camera_codecs,
                *self.gcs_codecs,
                self.gcs_decoder,
            )
            if c.signing_timestamp is not None
        ]
        """Impaired uplinks: what arrives is read once for the lockstep barrier, before
        the link decides its fate (this codec's error counts mean nothing)."""
        self.dead: set[int] = set()
        """Vehicles whose companion process is dead: what still comes from it is dropped."""
        self.rejoining: set[int] = set()
        """Vehicles whose new companion process has not been heard yet."""
        self.uplink_answered = [False] * n
        """Each companion (process) has sent a lockstep answer: until then its impaired
        uplink lets what it sends through unimpaired (see ``receive_link``)."""
        self._restarts: dict[int, list[int]] = {}
        """Restarts asked for by the runner (``companion_died``): step -> vehicle indices."""
        self.process_events: list[ProcessEvent] = []
        self._last_telemetry: list[bytes | None] = [None] * n
        """The last telemetry datagram each companion was given (``keepalive``)."""
        self.frame_index = 0
        self.counters: Counter[str] = Counter()
        self.outgoing: list[Datagram] = []
        self.tlog: list[bytes] = []
        self.truth_rows: list[tuple[Any, ...]] = []
        self._kinematics = self._compute_kinematics()
        self._stamp_step = -1
        self._stamp_bytes = b""
        self.started = False

    def start(self) -> None:
        """Emit the camera frame and telemetry of t = 0; the runner calls it once its
        expected companions are listening, so that every run sees the same first frame."""
        if not self.started:
            self.started = True
            self._emit_step_outputs()

    # -- time ---------------------------------------------------------------

    @property
    def time_s(self) -> float:
        return self.step_index * self.dt_s

    @property
    def time_boot_ms(self) -> int:
        return time_boot_ms(self.time_s)

    @property
    def _stamp(self) -> bytes:
        """tlog stamp of the current step (cached: many frames share it)."""
        if self._stamp_step != self.step_index:
            self._stamp_step = self.step_index
            self._stamp_bytes = _STAMP.pack(round(self.time_s * 1e6))
        return self._stamp_bytes

    def _compute_kinematics(self) -> list[Kinematics]:
        t = self.time_s
        out = []
        for row, a, guard in zip(
            self.state.tolist(), self.applied.tolist(), self.v_min_m_s.tolist(), strict=True
        ):
            v = max(row[3], guard)
            pos = (row[0], row[1], row[2])
            out.append(Kinematics(t, pos, row[3], row[4], row[5], a[2] / v, -a[1] / v))
        return out

    def step(self) -> None:
        """Advance the world by one step."""
        t = self.time_s
        self._deliver_inbound()
        accel = []
        for vehicle, k in zip(self.vehicles, self._kinematics, strict=True):
            vehicle.tick(k)
            accel.append(vehicle.input_accel(k))
            self._drain_outbox(vehicle)
        self.applied = np.array(accel, dtype=np.float64)
        for vehicle, row, a in zip(self.vehicles, self.state.tolist(), accel, strict=True):
            self.truth_rows.append(
                (t, vehicle.sysid, *row, *a, vehicle.flight.mode.name, int(vehicle.flight.armed))
            )
        self.state = rk4_step(self.state, self.applied, self.v_min_m_s, self.dt_s)
        self.step_index += 1
        self.history.push(self.step_index, self.state)
        for owed in self.owed:
            owed.clear()
        self._kinematics = self._compute_kinematics()
        self._emit_step_outputs()

    # -- lockstep -------------------------------------------------------------

    def lockstep_pending(self) -> list[int]:
        """Vehicles whose companion has not yet answered the current step.

        Every vehicle whose companion link has been heard from is waited for
        (so that arming and mode changes land on the same step in every run),
        except one that missed a deadline, until it answers a step again.
        """
        return [
            i
            for i, owed in enumerate(self.owed)
            if owed and i not in self.missed and i not in self.dead and i not in self.rejoining
        ]

    def keepalive(self) -> None:
        """While the plant waits (for a restarted companion), give every other companion
        its last telemetry datagram again, past the link's model: the same stamp asks for
        no answer, and a companion that hears nothing for a second would announce itself
        on its own clock -- datagrams no step paces, which must not draw from a link's
        random stream. Not logged (the tlog has them once)."""
        for i, data in enumerate(self._last_telemetry):
            if data is not None and i not in self.dead and i not in self.rejoining:
                self.outgoing.append(Datagram(Channel.LINK, i, data))
                self.counters["lockstep_keepalives"] += 1

    def rejoin_pending(self) -> list[int]:
        """Vehicles whose restarted companion the plant waits for before it steps on
        (in lockstep, so that the new process joins at the same step in every run)."""
        return sorted(self.rejoining)

    def mark_missed(self, indices: list[int]) -> None:
        """The step proceeds without these vehicles' setpoints (counted)."""
        for i in indices:
            self.missed.add(i)
            self.vehicles[i].counters.lockstep_misses += 1
        if indices:
            self.counters["lockstep_missed_steps"] += 1

    # -- input --------------------------------------------------------------

    def receive_link(self, index: int, data: bytes) -> int:
        """A datagram on vehicle ``index``'s companion link; returns its valid message count
        (as it arrived: the uplink may still lose or delay it) -- on a signed link its
        validly signed ones only: the runner takes the sender for the companion's address
        when this is not 0, and an unsigned HEARTBEAT (accepted on a signed link) from
        anyone must not take the companion's telemetry away."""
        if index in self.dead:
            self.counters["uplink_from_dead_companion"] += 1
            return 0
        pipe = self.links.pipe_or_count("uplink", index) if self.started else None
        if pipe is None:
            return self._deliver_link(index, data)
        arrived = self.arrival_codecs[index].decode(data).messages
        vehicle = self.vehicles[index]
        answers = [
            msg
            for msg in arrived
            if msg.get_msgId() in LOCKSTEP_ANSWERS
            and vehicle.addressed(int(msg.target_system), int(msg.target_component))
        ]
        if not answers and not self.uplink_answered[index]:
            # Before a companion's first answer it only introduces itself, on its own
            # clock (a HEARTBEAT a second until telemetry reaches it): paced by no step,
            # what it sends then must not draw from the link's random stream.
            self.counters["uplink_unimpaired_before_first_answer"] += 1
            return self._deliver_link(index, data)
        self.uplink_answered[index] = True
        for msg in answers:
            self._answer(index, int(msg.time_boot_ms))
        arrived = self._authenticated(index, arrived)
        if arrived:
            self._opened(index)
        if _from_vehicle_system(arrived, vehicle.sysid):
            self._heard(index)
        pipe.send(data, self.time_s, outage=self.schedule.out("uplink", index, self.step_index))
        for delivered in pipe.deliver(self.time_s):
            self._deliver_link(index, delivered)
        return len(arrived)

    def _authenticated(self, index: int, messages: list[MavMessage]) -> list[MavMessage]:
        """What may speak for the companion: every valid message on an unsigned link, the
        signed ones on a signed link (an allowed unsigned HEARTBEAT is applied, but makes
        no one the companion)."""
        if self.link_codecs[index].signing_timestamp is None:
            return messages
        return [m for m in messages if m.get_signed()]

    def _deliver_inbound(self) -> None:
        """Datagrams from companions and the station that are due at this step."""
        t = self.time_s
        for (link, index), pipe in self.links.pipes.items():
            if link == "uplink":
                for data in pipe.deliver(t):
                    if index not in self.dead:
                        self._deliver_link(index, data)
            elif link == GCS_INBOUND:
                for data in pipe.deliver(t):
                    self._deliver_gcs(data)

    def _deliver_link(self, index: int, data: bytes) -> int:
        decoded = self.link_codecs[index].decode(data)
        self._count_errors("link", decoded.errors)
        vehicle = self.vehicles[index]
        for msg in decoded.messages:
            self.tlog.append(self._stamp + msg.get_msgbuf())
            self._handle_from_companion(vehicle, msg)
        speaking = self._authenticated(index, decoded.messages)
        if speaking:
            self._opened(index)
        if self._hearing(index) and _from_vehicle_system(speaking, vehicle.sysid):
            self._heard(index)
        return len(speaking)

    def open_link(self, index: int) -> None:
        """Vehicle ``index``'s telemetry streams on its link from now on, before anyone
        speaks there (the runner knows where its companion is: a configured address)."""
        self._opened(index)

    def _opened(self, index: int) -> None:
        if self.link_open[index]:
            return
        self.link_open[index] = True
        if self.started and not self.peer_heard[index]:  # a tool: the step's telemetry now
            self._emit_link_telemetry(self.vehicles[index], self._kinematics[index])

    def _hearing(self, index: int) -> bool:
        """Whether hearing vehicle ``index``'s companion would change anything (else
        ``_heard`` does nothing, and what a datagram holds need not be looked at)."""
        return not self.peer_heard[index] or index in self.rejoining

    def _heard(self, index: int) -> None:
        if not self._hearing(index):
            return
        self.peer_heard[index] = True
        if index in self.rejoining:
            self.rejoining.discard(index)
            self.predictors[index].reset()
            self.counters["companions_rejoined"] += 1
        if self.started:  # the current step's telemetry went to nobody
            self._emit_link_telemetry(self.vehicles[index], self._kinematics[index])

    def _answer(self, index: int, stamp_ms: int) -> None:
        """Lockstep: a setpoint stamped ``stamp_ms`` arrived from vehicle ``index``'s companion."""
        owed = self.owed[index]
        if stamp_ms in owed:
            owed.discard(stamp_ms)
            self.missed.discard(index)

    def receive_gcs(self, data: bytes) -> int:
        """A datagram from the ground station; returns its valid message count (as it
        arrived: the link may still lose or delay it)."""
        pipe = self.links.pipe(GCS_INBOUND, 0) if self.started else None
        if pipe is None:
            if self.started:
                self.links.counted(GCS_INBOUND, 0)
            return self._deliver_gcs(data)
        pipe.send(data, self.time_s)
        count = 0
        for delivered in pipe.deliver(self.time_s):
            count += self._deliver_gcs(delivered)
        return count

    def _deliver_gcs(self, data: bytes) -> int:
        decoded = self.gcs_decoder.decode(data)
        self._count_errors("gcs", decoded.errors)
        for msg in decoded.messages:
            self.tlog.append(self._stamp + msg.get_msgbuf())
            self._handle_from_gcs(msg)
        return len(decoded.messages)

    def _count_errors(self, link: str, errors: list[Any]) -> None:
        if errors:
            self.counters[f"{link}_datagrams_with_errors"] += 1
            for error in errors:
                self.counters[f"{link}_error_{error.kind.value}"] += 1

    def _handle_from_companion(self, vehicle: Vehicle, msg: MavMessage) -> None:
        msg_type = msg.get_type()
        targets = _targets(msg)
        for_autopilot = targets is not None and vehicle.addressed(*targets)
        if msg_type in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"):
            if not for_autopilot:
                vehicle.refuse_wrong_target()
                return
            if msg_type == "SET_ATTITUDE_TARGET":
                vehicle.take_attitude_target(msg, self.time_s)
            else:
                vehicle.take_setpoint(msg, self.time_s)
            self._answer(vehicle.index, int(msg.time_boot_ms))
            self._drain_outbox(vehicle)
            return
        if for_autopilot:
            self._handle_for_autopilot(vehicle, msg, Link.COMPANION)
        elif targets is None or targets[0] != vehicle.sysid:
            self._forward_to_gcs(vehicle.index, msg)
        self._drain_outbox(vehicle)

    def _handle_from_gcs(self, msg: MavMessage) -> None:
        targets = _targets(msg)
        for vehicle in self.vehicles:
            if targets is not None and vehicle.addressed(*targets):
                self._handle_for_autopilot(vehicle, msg, Link.GCS)
                self._drain_outbox(vehicle)
            elif targets is None and vehicle.service(
                msg, Link.GCS, self._kinematics[vehicle.index]
            ):
                self._drain_outbox(vehicle)  # an untargeted request (TIMESYNC) is for everyone
            if targets is None or (
                targets[0] in (0, vehicle.sysid) and targets[1] in (0, COMPANION_COMPONENT_ID)
            ):
                self._forward_to_companion(vehicle.index, msg)

    def _handle_for_autopilot(self, vehicle: Vehicle, msg: MavMessage, link: Link) -> None:
        msg_type = msg.get_type()
        if msg_type in ("COMMAND_LONG", "COMMAND_INT"):
            vehicle.command(msg, link, self._kinematics[vehicle.index])
        elif msg_type == "SET_POSITION_TARGET_LOCAL_NED":
            vehicle.take_setpoint(msg, self.time_s)
        elif msg_type == "SET_ATTITUDE_TARGET":
            vehicle.take_attitude_target(msg, self.time_s)
        elif msg_type == "SET_MODE" and vehicle.set_mode_message(
            msg, link, self._kinematics[vehicle.index]
        ):
            pass
        elif not vehicle.service(msg, link, self._kinematics[vehicle.index]):
            self.counters[f"ignored_{msg_type.lower()}"] += 1

    def _forward_to_gcs(self, index: int, msg: MavMessage) -> None:
        if self.gcs_enabled:
            self._through(Channel.GCS, index, bytes(msg.get_msgbuf()))

    def _forward_to_companion(self, index: int, msg: MavMessage) -> None:
        if self.link_open[index]:
            self._through(Channel.LINK, index, bytes(msg.get_msgbuf()))

    # -- output -----------------------------------------------------------------

    def take_outgoing(self) -> list[Datagram]:
        out, self.outgoing = self.outgoing, []
        return out

    def _drain_outbox(self, vehicle: Vehicle) -> None:
        if not vehicle.outbox:
            return
        link_frames, gcs_frames = [], []
        for link, msg in vehicle.outbox:
            if link in (None, Link.COMPANION) and self.link_open[vehicle.index]:
                link_frames += self._encoded(self.link_codecs[vehicle.index], [msg])
            if link in (None, Link.GCS) and self.gcs_enabled:
                gcs_frames += self._encoded(self.gcs_codecs[vehicle.index], [msg])
        vehicle.outbox.clear()
        self._send(Channel.LINK, vehicle.index, link_frames)
        self._send(Channel.GCS, vehicle.index, gcs_frames)

    def _encoded(self, codec: MavCodec, messages: list[MavMessage]) -> list[bytes]:
        """Frames of ``messages``; one whose values do not fit its fields (what a peer's
        command or parameter led to) is counted and left out, never raised."""
        frames = []
        for msg in messages:
            try:
                frames.append(codec.encode(msg))
            except (struct.error, OverflowError, ValueError, TypeError):
                self.counters[f"encode_errors_{msg.get_type().lower()}"] += 1
        return frames

    def _send(self, channel: Channel, index: int, frames: list[bytes]) -> None:
        """Frames the plant says on a channel: logged as sent, then onto the link
        (``index`` is the vehicle's, also on the ground-station channel)."""
        if not frames:
            return
        stamp = self._stamp
        tlog = self.tlog
        for frame in frames:
            tlog.append(stamp + frame)
        self._through(channel, index, b"".join(frames))

    def _through(self, channel: Channel, index: int, data: bytes) -> None:
        link = _LINK_OF[channel]
        pipe = self.links.pipe_or_count(link, index) if self.started else None
        if pipe is None:
            self.outgoing.append(Datagram(channel, index, data))
            return
        pipe.send(data, self.time_s, outage=self.schedule.out(link, index, self.step_index))
        self._released(channel, index, pipe)

    def _released(self, channel: Channel, index: int, pipe: LinkImpairment) -> None:
        """What an impaired channel delivers by now."""
        for data in pipe.deliver(self.time_s):
            if channel is Channel.LINK:
                stamp = self.predictors[index].delivered(data)
                if stamp is not None and self.peer_heard[index]:
                    self.owed[index].add(stamp)
                    self._last_telemetry[index] = data
            self.outgoing.append(Datagram(channel, index, data))

    def _emit_step_outputs(self) -> None:
        if self._signed_codecs:
            now = self.signing_now()
            for codec in self._signed_codecs:
                codec.advance_signing_timestamp(now)
        self._process_events()
        outbound = self.links.outbound
        for index, pipe in outbound["camera"]:
            self._released(Channel.CAMERA, index, pipe)
        self._emit_camera_frame()
        step = self.step_index
        for channel in (Channel.LINK, Channel.GCS):
            for index, pipe in outbound[_LINK_OF[channel]]:
                self._released(channel, index, pipe)
        for vehicle, k in zip(self.vehicles, self._kinematics, strict=True):
            i = vehicle.index
            if self.link_open[i]:
                self._emit_link_telemetry(vehicle, k)
            if self.gcs_enabled:
                codec = self.gcs_codecs[i]
                messages = vehicle.telemetry(Link.GCS, step, k, self.boot_unix_us)
                self._send(Channel.GCS, i, self._encoded(codec, messages))

    def _emit_link_telemetry(self, vehicle: Vehicle, k: Kinematics) -> None:
        codec = self.link_codecs[vehicle.index]
        messages = vehicle.telemetry(Link.COMPANION, self.step_index, k, self.boot_unix_us)
        frames = self._encoded(codec, messages)
        ms = k.time_boot_ms
        position = local_position_ned_fields(ms, k.pos_ned_m, k.speed_m_s, k.chi_rad, k.gamma_rad)
        attitude = vehicle.attitude_fields(k)
        frames.append(codec.encode_fields(MSG_ID_LOCAL_POSITION_NED, *position))
        frames.append(codec.encode_fields(MSG_ID_ATTITUDE, *attitude))
        self._send(Channel.LINK, vehicle.index, frames)
        if self.links.pipe("downlink", vehicle.index) is None and self.peer_heard[vehicle.index]:
            self.owed[vehicle.index].add(ms)  # else the predictor says what is owed
            self._last_telemetry[vehicle.index] = self.outgoing[-1].data

    def _camera_due(self) -> bool:
        rate = self.config.camera.rate_hz * self.dt_s
        k = self.step_index
        return k == 0 or math.floor(k * rate + 1e-9) > math.floor((k - 1) * rate + 1e-9)

    def _emit_camera_frame(self) -> None:
        if not self.config.camera.enabled or not self._camera_due():
            return
        camera = self.config.camera
        image_time_s = max(0.0, self.time_s - camera.latency_s)
        states = self.history.at(image_time_s)
        detections, counts = camera_frame(states, camera, self.rng)
        self.counters["camera_detections"] += counts.detected
        self.counters["camera_outside_fov"] += counts.outside_fov
        self.counters["camera_occluded"] += counts.occluded
        self.counters["camera_outside_range"] += counts.outside_range
        self.counters["camera_dropped"] += counts.dropped
        time_usec = round(image_time_s * 1e6)
        frames: dict[int, list[bytes]] = {}
        detected_flag = mavlink.FORMATION_CAMERA_FLAGS_DETECTED
        schedule = self.schedule
        codecs, sysids, frame_index = self.camera_codecs, self._sysids, self.frame_index
        range_sigma_m, angle_sigma_rad = camera.range_sigma_m, camera.angle_sigma_rad
        for observer, detected, range_m, azimuth_rad, elevation_rad in detections:
            if schedule.any and schedule.blind(observer, self.step_index):
                self.counters["camera_blackout_detections"] += 1
                continue
            frame = codecs[observer].encode_fields(
                MSG_ID_CAMERA_RELATIVE_BEARING,
                time_usec,
                frame_index,
                sysids[observer],
                sysids[detected],
                range_m,
                azimuth_rad,
                elevation_rad,
                range_sigma_m,
                angle_sigma_rad,
                detected_flag,
            )
            observer_frames = frames.get(observer)
            if observer_frames is None:
                frames[observer] = [frame]
            else:
                observer_frames.append(frame)
        for index, observer_frames in frames.items():
            self._send(Channel.CAMERA, index, observer_frames)
        self.frame_index += 1

    # -- companion processes ------------------------------------------------------

    def signing_now(self) -> int:
        """The signing clock: the runner's wall clock, or simulation time."""
        clock = self._signing_clock_us
        if clock is not None:
            return signing_timestamp(clock())
        # No boot time (in memory): simulation time from the signing epoch itself.
        boot_us = self.boot_unix_us or SIGNING_EPOCH_UNIX_US
        return signing_timestamp(boot_us + round(self.time_s * 1e6))

    def _forget_companion_stream(self, index: int) -> None:
        """A companion died: its successor signs a new stream (a restarted process's clock
        may be behind the dead one's last timestamps)."""
        sysid = self.vehicles[index].sysid
        for codec in (self.link_codecs[index], self.arrival_codecs[index]):
            codec.forget_stream(LINK_IDS["companion"], sysid, COMPANION_COMPONENT_ID)

    def companion_died(self, index: int, restart_after_s: float | None = None) -> None:
        """The runner saw vehicle ``index``'s companion die; with ``restart_after_s`` it
        wants a ``companion_restart`` announced that much simulation time later."""
        if index not in self.dead:
            self.dead.add(index)
            self.rejoining.discard(index)
            self.counters["companions_died"] += 1
        if restart_after_s is not None:
            steps = min(restart_after_s, self.config.duration_s) / self.dt_s
            step = self.step_index + max(1, math.ceil(steps - 1e-9))
            self._restarts.setdefault(step, []).append(index)

    def take_process_events(self) -> list[ProcessEvent]:
        out, self.process_events = self.process_events, []
        return out

    def _process_events(self) -> None:
        if not self.schedule.process and not self._restarts:
            return
        step = self.step_index
        due = list(self.schedule.process_events(step))
        due += [ProcessEvent("companion_restart", i, step) for i in self._restarts.pop(step, [])]
        for event in due:
            if event.kind == "companion_kill":
                self.dead.add(event.index)
                self.rejoining.discard(event.index)
            elif event.index in self.dead:
                self.dead.discard(event.index)
                self.rejoining.add(event.index)
                self.uplink_answered[event.index] = False  # a new process
                self._forget_companion_stream(event.index)
            else:
                continue  # a restart of a companion that is alive: nothing to start
            self.process_events.append(event)

    # -- records ----------------------------------------------------------------

    def counters_dict(self) -> dict[str, object]:
        codecs = {
            "link": self.link_codecs,
            "gcs": [self.gcs_decoder],
        }
        return {
            "steps": self.step_index,
            "plant": dict(sorted(self.counters.items())),
            "frames_lost": {name: sum(c.frames_lost for c in cs) for name, cs in codecs.items()},
            "vehicles": {str(v.sysid): v.counters.as_dict() for v in self.vehicles},
            "links": self.links.counters([v.sysid for v in self.vehicles]),
        }


def _from_vehicle_system(messages: list[MavMessage], sysid: int) -> bool:
    """Whether any of ``messages`` comes from the vehicle's companion: a companion
    computer shares its vehicle's system id; a ground-station tool on the same link
    (e.g. on its TCP endpoint) does not, nor is ``formation camera`` (the vehicle's id,
    the camera component) or the autopilot itself a companion -- none of them may start
    the lockstep wait for a companion or stand in for a restarted one."""
    return any(
        m.get_srcSystem() == sysid and m.get_srcComponent() not in NOT_COMPANION_COMPONENTS
        for m in messages
    )


def _targets(msg: MavMessage) -> tuple[int, int] | None:
    """(target_system, target_component) of a message, None if it has no target."""
    system = getattr(msg, "target_system", None)
    if system is None:
        return None
    return int(system), int(getattr(msg, "target_component", 0))
