"""Scripted events of a scenario, and when each is in force, in simulation steps.

A scenario's ``events:`` list names what goes wrong and when: a camera that
goes blind, a link that drops out, a companion process that dies or starts
again. ``EventSchedule`` turns them into step intervals once, so that the
plant core asks cheap questions in its per-step loop (is UAV i's camera
blind at step k? is its uplink out?), and events land on the same step in
every run.

An event at ``t_s`` happens at step ``round(t_s / dt_s)``: from the moment
the plant reaches that time, before it emits that step's camera frames and
telemetry. An interval event covers the steps ``[start, start + duration)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import Field

from mavlink_dialect.config_base import Model, SystemId

LinkName = Literal["camera", "uplink", "downlink", "gcs"]
"""The channels of a vehicle: camera stream (plant -> companion), uplink (companion ->
autopilot), downlink (autopilot -> companion), gcs (autopilot -> ground station)."""


class CameraBlackout(Model):
    kind: Literal["camera_blackout"]
    t_s: float = Field(ge=0)
    """Simulation time the camera of ``uav`` stops detecting anything."""
    uav: SystemId
    duration_s: float = Field(gt=0)
    """How long it detects nothing."""


class LinkOutage(Model):
    kind: Literal["link_outage"]
    t_s: float = Field(ge=0)
    uav: SystemId
    duration_s: float = Field(gt=0)
    links: tuple[LinkName, ...] = Field(default=("uplink", "downlink"), min_length=1)
    """Which of the vehicle's channels carry nothing meanwhile."""


class CompanionKill(Model):
    kind: Literal["companion_kill"]
    t_s: float = Field(ge=0)
    """The companion process of ``uav`` dies abruptly (SIGKILL) at this time."""
    uav: SystemId


class CompanionRestart(Model):
    kind: Literal["companion_restart"]
    t_s: float = Field(ge=0)
    """A new companion process for ``uav`` starts at this time (after a kill)."""
    uav: SystemId


EventConfig = Annotated[
    CameraBlackout | LinkOutage | CompanionKill | CompanionRestart, Field(discriminator="kind")
]


def event_end_s(event: EventConfig) -> float:
    """When an event is over: its interval's end, or its instant."""
    duration = getattr(event, "duration_s", 0.0)
    return float(event.t_s + duration)


@dataclass(frozen=True, slots=True)
class ProcessEvent:
    """A companion to kill or to start, announced by the plant at its step."""

    kind: str
    index: int
    """0-based vehicle index."""
    step: int


class EventSchedule:
    """Events in steps, keyed for the questions the plant core asks every step."""

    def __init__(self, events: tuple[EventConfig, ...], sysids: list[int], dt_s: float) -> None:
        index = {sysid: i for i, sysid in enumerate(sysids)}
        self.blackouts: dict[int, list[tuple[int, int]]] = {}
        self.outages: dict[tuple[str, int], list[tuple[int, int]]] = {}
        self.process: dict[int, list[ProcessEvent]] = {}
        for event in events:
            i = index[event.uav]
            start = round(event.t_s / dt_s)
            if isinstance(event, CameraBlackout):
                end = start + max(1, round(event.duration_s / dt_s))
                self.blackouts.setdefault(i, []).append((start, end))
            elif isinstance(event, LinkOutage):
                end = start + max(1, round(event.duration_s / dt_s))
                for link in event.links:
                    self.outages.setdefault((link, i), []).append((start, end))
            else:
                self.process.setdefault(start, []).append(ProcessEvent(event.kind, i, start))
        self.any = bool(events)

    def blind(self, index: int, step: int) -> bool:
        """The camera of vehicle ``index`` detects nothing at ``step``."""
        return _within(self.blackouts.get(index), step)

    def out(self, link: str, index: int, step: int) -> bool:
        """Vehicle ``index``'s ``link`` carries nothing at ``step``."""
        return _within(self.outages.get((link, index)), step)

    def process_events(self, step: int) -> list[ProcessEvent]:
        return self.process.get(step, [])


def _within(intervals: list[tuple[int, int]] | None, step: int) -> bool:
    return intervals is not None and any(start <= step < end for start, end in intervals)
