"""The plant's channels as impaired links: which datagrams pass, when, and what it counts.

Every vehicle has four channels (``sitl_plant.events.LinkName``): its camera
stream, its companion's uplink, its autopilot's downlink and its traffic to
the ground station; what the station sends is one more. A channel whose
scenario configures no impairment and no scripted outage has no model at
all (``pipe`` is None): its datagrams go out at once, only counted, so that
a perfect world costs nothing. Every other channel has its own
``LinkImpairment`` with its own random stream, drawn from the scenario's
seed and the channel's place, so two lockstep runs stay byte-identical
whatever the other channels do.

Lockstep and the downlink. The plant steps when every companion has answered
the telemetry it was given. With a perfect downlink that is the telemetry of
the current step; through an impaired one it is whatever was delivered this
step -- nothing, an older step, two steps at once, a corrupted frame. The
plant predicts the answers from what it delivered, by the lockstep contract
of a companion: one setpoint (SET_POSITION_TARGET_LOCAL_NED, or the ardupilot
profile's SET_ATTITUDE_TARGET), stamped with its ``time_boot_ms``, for every
delivered telemetry datagram whose LOCAL_POSITION_NED and ATTITUDE share a
stamp that differs from the stamp it answered last, where telemetry older
than what it already has is dropped (``AnswerPredictor``).
"""

from __future__ import annotations

import numpy as np

from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID as AUTOPILOT_ID
from sitl_plant.config import PlantConfig
from sitl_plant.events import EventSchedule
from sitl_plant.impairment import ImpairmentConfig, LinkImpairment

VEHICLE_LINKS = ("camera", "uplink", "downlink", "gcs")
GCS_INBOUND = "gcs_inbound"
"""Key of what the ground station sends, in ``counters.json``'s ``links``."""
_STREAM_KEY = 0x4C494E4B
"""Spawn key of the link streams: independent of the camera's stream (the bare seed)."""


def _rng(seed: int, index: int, link: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_STREAM_KEY, index, link)))


class LinkLayer:
    def __init__(self, config: PlantConfig, schedule: EventSchedule) -> None:
        self.pipes: dict[tuple[str, int], LinkImpairment] = {}
        self.ideal_sent: dict[tuple[str, int], int] = {}
        n = len(config.vehicles)
        for index, vehicle in enumerate(config.vehicles):
            for code, link in enumerate(VEHICLE_LINKS):
                self._add(link, index, getattr(vehicle.links, link), config.seed, code, schedule)
        self._add(GCS_INBOUND, 0, config.gcs_inbound, config.seed, len(VEHICLE_LINKS), schedule, n)
        self.outbound: dict[str, list[tuple[int, LinkImpairment]]] = {
            name: [(i, p) for (link, i), p in sorted(self.pipes.items()) if link == name]
            for name in ("camera", "downlink", "gcs")
        }
        """The impaired channels the plant sends on, by name, with their vehicle index
        (each step releases what they deliver)."""

    def _add(
        self,
        link: str,
        index: int,
        impairment: ImpairmentConfig,
        seed: int,
        code: int,
        schedule: EventSchedule,
        rng_index: int | None = None,
    ) -> None:
        key = (link, index)
        if impairment.ideal and key not in schedule.outages:
            self.ideal_sent[key] = 0
        else:
            rng = _rng(seed, index if rng_index is None else rng_index, code)
            self.pipes[key] = LinkImpairment(impairment, rng)

    def pipe(self, link: str, index: int) -> LinkImpairment | None:
        return self.pipes.get((link, index))

    def counted(self, link: str, index: int) -> None:
        """A datagram went through a perfect channel."""
        self.ideal_sent[(link, index)] += 1

    def pipe_or_count(self, link: str, index: int) -> LinkImpairment | None:
        """``pipe``, and a perfect channel's datagram ``counted``, in one look-up."""
        key = (link, index)
        pipe = self.pipes.get(key)
        if pipe is None:
            self.ideal_sent[key] += 1
        return pipe

    def counters(self, sysids: list[int]) -> dict[str, object]:
        """``counters.json``'s ``links``: per vehicle (by system id) and channel."""
        channels = {key: _ideal_counters(sent) for key, sent in self.ideal_sent.items()}
        channels.update((key, pipe.counters()) for key, pipe in self.pipes.items())
        out: dict[str, object] = {GCS_INBOUND: channels.pop((GCS_INBOUND, 0))}
        for index, sysid in enumerate(sysids):
            out[str(sysid)] = {link: channels[(link, index)] for link in sorted(VEHICLE_LINKS)}
        return out


def _ideal_counters(sent: int) -> dict[str, object]:
    return {
        "sent": sent,
        "delivered": sent,
        "lost_random": 0,
        "lost_burst": 0,
        "lost_queue": 0,
        "lost_outage": 0,
        "duplicated": 0,
        "corrupted": 0,
        "delay_s": dict.fromkeys(("p50", "p99", "max"), 0.0 if sent else None),
    }


REBOOT_BACKWARDS_MS = 1000
REBOOT_CONFIRMATIONS = 3
"""The companion takes this many positions in a row stamped more than
``REBOOT_BACKWARDS_MS`` before the latest for an autopilot restart (companion/core.py)."""


class AnswerPredictor:
    """Which setpoint stamps a lockstep companion owes for the downlink datagrams it got."""

    def __init__(self, sysid: int) -> None:
        self._codec = MavCodec(0, 0)
        self._sysid = sysid
        self.reset()

    def reset(self) -> None:
        """A new companion process: it has answered nothing yet."""
        self._position_ms: int | None = None
        self._attitude_ms: int | None = None
        self._answered_ms: int | None = None
        self._backwards = 0

    def delivered(self, data: bytes) -> int | None:
        """The stamp the companion answers after ``data``, if it answers (as
        ``CompanionCore.receive_link``: at most once per datagram, the last new stamp)."""
        owed = None
        for msg in self._codec.decode(data).messages:
            if msg.get_srcSystem() != self._sysid or msg.get_srcComponent() != AUTOPILOT_ID:
                continue
            msg_id = msg.get_msgId()
            if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                stamp_ms = int(msg.time_boot_ms)
                if self._restarted(stamp_ms):
                    self.reset()
                    owed = None
                self._position_ms = _newest(self._position_ms, stamp_ms)
            elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
                self._attitude_ms = _newest(self._attitude_ms, int(msg.time_boot_ms))
            stamp = self._position_ms
            if stamp is not None and stamp == self._attitude_ms and stamp != self._answered_ms:
                owed = stamp
        if owed is not None:
            self._answered_ms = owed
        return owed

    def _restarted(self, stamp_ms: int) -> bool:
        """The companion's test for an autopilot restart (never the plant's, but a downlink
        that delays by seconds makes it look like one)."""
        latest = self._position_ms if self._attitude_ms is not None else None
        if latest is None or stamp_ms >= latest - REBOOT_BACKWARDS_MS:
            self._backwards = 0
            return False
        self._backwards += 1
        return self._backwards >= REBOOT_CONFIRMATIONS


def _newest(latest_ms: int | None, stamp_ms: int) -> int:
    return stamp_ms if latest_ms is None else max(latest_ms, stamp_ms)
