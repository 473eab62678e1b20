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

Records -- the truth rows, every valid frame sent or received stamped with
simulation time, and counters -- are accumulated for the runner to write.
"""

from __future__ import annotations

import enum
import math
import struct
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from mavlink_dialect.codec import MavCodec, MavMessage
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import (
    AUTOPILOT_COMPONENT_ID,
    CAMERA_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
)
from mavlink_dialect.telemetry import attitude_fields, local_position_ned_fields, time_boot_ms
from sitl_plant.camera import camera_frame
from sitl_plant.config import PlantConfig
from sitl_plant.dynamics import rk4_step
from sitl_plant.history import StateHistory
from sitl_plant.links import Link
from sitl_plant.telemetry_messages import Kinematics
from sitl_plant.vehicle import Vehicle

_STAMP = struct.Struct(">Q")
MSG_ID_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_ID_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_ID_CAMERA_RELATIVE_BEARING = mavlink.MAVLINK_MSG_ID_CAMERA_RELATIVE_BEARING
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
    """The ground-station link (``index`` is unused, 0)."""


@dataclass(frozen=True, slots=True)
class Datagram:
    channel: Channel
    index: int
    data: bytes


class PlantCore:
    """The simulated world and its autopilots."""

    def __init__(self, config: PlantConfig, boot_unix_us: int = 0) -> None:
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
        self.link_codecs = [MavCodec(v.sysid, AUTOPILOT_COMPONENT_ID) for v in self.vehicles]
        self.camera_codecs = [MavCodec(v.sysid, CAMERA_COMPONENT_ID) for v in self.vehicles]
        self.gcs_codecs = [MavCodec(v.sysid, AUTOPILOT_COMPONENT_ID) for v in self.vehicles]
        self.gcs_decoder = MavCodec(0, 0)
        self.gcs_enabled = config.gcs is not None
        self.by_sysid = {v.sysid: v for v in self.vehicles}
        self.peer_heard = [False] * n
        self.answered: set[int] = set()
        self.missed: set[int] = set()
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
        self.answered.clear()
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
            for i, heard in enumerate(self.peer_heard)
            if heard and i not in self.answered and i not in self.missed
        ]

    def mark_missed(self, indices: list[int]) -> None:
        """The step proceeds without these vehicles' setpoints (counted)."""
        for i in indices:
            self.missed.add(i)
            self.vehicles[i].counters.lockstep_misses += 1
        if indices:
            self.counters["lockstep_missed_steps"] += 1

    # -- input --------------------------------------------------------------

    def receive_link(self, index: int, data: bytes) -> int:
        """A datagram on vehicle ``index``'s companion link; returns its valid message count."""
        decoded = self.link_codecs[index].decode(data)
        self._count_errors("link", decoded.errors)
        vehicle = self.vehicles[index]
        for msg in decoded.messages:
            self.tlog.append(self._stamp + msg.get_msgbuf())
            self._handle_from_companion(vehicle, msg)
        if decoded.messages and not self.peer_heard[index]:
            self.peer_heard[index] = True
            if self.started:  # the current step's telemetry went to nobody
                self._emit_link_telemetry(vehicle, self._kinematics[index])
        return len(decoded.messages)

    def receive_gcs(self, data: bytes) -> int:
        """A datagram from the ground station; returns its valid message count."""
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
        if msg_type == "SET_POSITION_TARGET_LOCAL_NED":
            if not for_autopilot:
                vehicle.refuse_wrong_target()
                return
            vehicle.take_setpoint(msg, self.time_s)
            if msg.time_boot_ms == self.time_boot_ms:
                self.answered.add(vehicle.index)
                self.missed.discard(vehicle.index)
            return
        if for_autopilot:
            self._handle_for_autopilot(vehicle, msg, Link.COMPANION)
        elif targets is None or targets[0] != vehicle.sysid:
            self._forward_to_gcs(msg)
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
        elif not vehicle.service(msg, link, self._kinematics[vehicle.index]):
            self.counters[f"ignored_{msg_type.lower()}"] += 1

    def _forward_to_gcs(self, msg: MavMessage) -> None:
        if self.gcs_enabled:
            self.outgoing.append(Datagram(Channel.GCS, 0, bytes(msg.get_msgbuf())))

    def _forward_to_companion(self, index: int, msg: MavMessage) -> None:
        if self.peer_heard[index]:
            self.outgoing.append(Datagram(Channel.LINK, index, bytes(msg.get_msgbuf())))

    # -- output -----------------------------------------------------------------

    def take_outgoing(self) -> list[Datagram]:
        out, self.outgoing = self.outgoing, []
        return out

    def _drain_outbox(self, vehicle: Vehicle) -> None:
        if not vehicle.outbox:
            return
        link_frames, gcs_frames = [], []
        for link, msg in vehicle.outbox:
            if link in (None, Link.COMPANION) and self.peer_heard[vehicle.index]:
                link_frames += self._encoded(self.link_codecs[vehicle.index], [msg])
            if link in (None, Link.GCS) and self.gcs_enabled:
                gcs_frames += self._encoded(self.gcs_codecs[vehicle.index], [msg])
        vehicle.outbox.clear()
        self._send(Channel.LINK, vehicle.index, link_frames)
        self._send(Channel.GCS, 0, gcs_frames)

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
        if not frames:
            return
        stamp = self._stamp
        self.tlog.extend(stamp + frame for frame in frames)
        self.outgoing.append(Datagram(channel, index, b"".join(frames)))

    def _emit_step_outputs(self) -> None:
        self._emit_camera_frame()
        step = self.step_index
        for vehicle, k in zip(self.vehicles, self._kinematics, strict=True):
            i = vehicle.index
            if self.peer_heard[i]:
                self._emit_link_telemetry(vehicle, k)
            if self.gcs_enabled:
                codec = self.gcs_codecs[i]
                messages = vehicle.telemetry(Link.GCS, step, k, self.boot_unix_us)
                self._send(Channel.GCS, 0, self._encoded(codec, messages))

    def _emit_link_telemetry(self, vehicle: Vehicle, k: Kinematics) -> None:
        codec = self.link_codecs[vehicle.index]
        messages = vehicle.telemetry(Link.COMPANION, self.step_index, k, self.boot_unix_us)
        frames = self._encoded(codec, messages)
        ms = k.time_boot_ms
        position = local_position_ned_fields(ms, k.pos_ned_m, k.speed_m_s, k.chi_rad, k.gamma_rad)
        attitude = attitude_fields(ms, k.chi_rad, k.gamma_rad, k.chi_rate_rad_s, k.gamma_rate_rad_s)
        frames.append(codec.encode_fields(MSG_ID_LOCAL_POSITION_NED, *position))
        frames.append(codec.encode_fields(MSG_ID_ATTITUDE, *attitude))
        self._send(Channel.LINK, vehicle.index, frames)

    def _camera_due(self) -> bool:
        rate = self.config.camera.rate_hz * self.dt_s
        k = self.step_index
        return k == 0 or math.floor(k * rate + 1e-9) > math.floor((k - 1) * rate + 1e-9)

    def _emit_camera_frame(self) -> None:
        if not self._camera_due():
            return
        camera = self.config.camera
        image_time_s = max(0.0, self.time_s - camera.latency_s)
        states = self.history.at(image_time_s)
        detections, counts = camera_frame(states, camera, self.rng)
        self.counters["camera_detections"] += counts.detected
        self.counters["camera_outside_fov"] += counts.outside_fov
        self.counters["camera_outside_range"] += counts.outside_range
        self.counters["camera_dropped"] += counts.dropped
        time_usec = round(image_time_s * 1e6)
        frames: dict[int, list[bytes]] = {}
        detected_flag = mavlink.FORMATION_CAMERA_FLAGS_DETECTED
        for d in detections:
            frame = self.camera_codecs[d.observer].encode_fields(
                MSG_ID_CAMERA_RELATIVE_BEARING,
                time_usec,
                self.frame_index,
                self.vehicles[d.observer].sysid,
                self.vehicles[d.detected].sysid,
                d.range_m,
                d.azimuth_rad,
                d.elevation_rad,
                camera.range_sigma_m,
                camera.angle_sigma_rad,
                detected_flag,
            )
            frames.setdefault(d.observer, []).append(frame)
        for index, observer_frames in frames.items():
            self._send(Channel.CAMERA, index, observer_frames)
        self.frame_index += 1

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
        }


def _targets(msg: MavMessage) -> tuple[int, int] | None:
    """(target_system, target_component) of a message, None if it has no target."""
    system = getattr(msg, "target_system", None)
    if system is None:
        return None
    return int(system), int(getattr(msg, "target_component", 0))
