"""The companions of a run as supervised child processes.

``formation run`` starts one companion per UAV and hands the plant's
process events to the ``Supervisor``: a scripted ``companion_kill`` is
carried out with SIGKILL, a ``companion_restart`` starts a new process for
that UAV (its log goes on in the same file). A companion that dies
otherwise is an unplanned death: the plant is told at once (``died SYSID``
on its control pipe, so that in lockstep it stops waiting for it), the
vehicle's autopilot is left to its setpoint-loss failsafe and the others fly
on. With ``supervision.restart: on_failure`` the plant is asked to announce a
restart ``restart_delay_s`` of simulation time later, which then runs like a
scripted one.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from formation.processes import Child
from formation.scenario import Scenario


class Companion(Protocol):
    """A companion as the supervisor sees it: its own process (``Child``) or one of a
    worker's (``formation.workers.WorkerMember``)."""

    name: str

    @property
    def process(self) -> Child: ...

    def poll(self) -> int | None: ...

    def kill(self) -> None: ...

    def log_tail(self, lines: int = 5) -> str: ...


@dataclass
class Death:
    """An unplanned companion death."""

    sysid: int
    name: str
    returncode: int
    t_s: float | None = None
    """Simulation time at which the plant learnt of it."""
    restarted_t_s: float | None = None
    said: str = ""
    """The last line of its log (why a companion that exits by itself did)."""

    def describe(self) -> str:
        code = self.returncode
        how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit status {code}"
        when = f" at t = {self.t_s:.2f} s" if self.t_s is not None else ""
        text = f"{self.name} died ({how}){when}"
        if self.said:
            text += f" ({self.said})"
        if self.restarted_t_s is not None:
            text += f", restarted at t = {self.restarted_t_s:.2f} s"
        return text


class Supervisor:
    def __init__(
        self,
        scenario: Scenario,
        start: Callable[[int, bool], Companion],
        plant: Child,
        first: dict[int, Companion] | None = None,
    ) -> None:
        """``start(sysid, restarted)`` starts the companion process of UAV ``sysid``;
        ``first``: the companions already started (workers), else each is started so."""
        self.supervision = scenario.supervision
        self._start = start
        self.plant = plant
        self.live: dict[int, Companion] = (
            first
            if first is not None
            else {v.sysid: start(v.sysid, False) for v in scenario.vehicles if v.companion}
        )
        self.gone: list[Companion] = []
        self._killed: set[int] = set()
        """``id`` of the processes killed by a scripted event: their death is expected."""
        self.deaths: list[Death] = []
        self.restarts: dict[int, int] = {}
        """Restarts asked for after unplanned deaths, per UAV."""

    @property
    def children(self) -> list[Child]:
        """Every companion process started, once each (a worker hosts several)."""
        return _unique([c.process for c in (*self.live.values(), *self.gone)])

    def on_event(self, kind: str, sysid: int, t_s: float) -> None:
        """A process event the plant announced at simulation time ``t_s``."""
        if kind == "companion_kill":
            child = self.live.get(sysid)
            if child is not None:
                self._killed.add(id(child))
                child.kill()
        elif kind == "companion_restart":
            self._retire(sysid)
            self.live[sysid] = self._start(sysid, True)
            for death in self.deaths:
                if death.sysid == sysid and death.restarted_t_s is None:
                    death.restarted_t_s = t_s
        elif kind == "companion_died":
            for death in self.deaths:
                if death.sysid == sysid and death.t_s is None:
                    death.t_s = t_s

    def check(self) -> None:
        """Notice companions that have exited."""
        for sysid, child in list(self.live.items()):
            code = child.poll()
            if code is None:
                continue
            self._retire(sysid)
            if id(child) in self._killed:
                continue
            self.deaths.append(Death(sysid, child.name, code, said=_last_line(child)))
            restarts = self.restarts.get(sysid, 0)
            restart = (
                self.supervision.restart == "on_failure"
                and restarts < self.supervision.max_restarts
            )
            if restart:
                self.restarts[sysid] = restarts + 1
            delay = f" {self.supervision.restart_delay_s!r}" if restart else ""
            self.plant.send(f"died {sysid}{delay}")

    def _retire(self, sysid: int) -> None:
        child = self.live.pop(sysid, None)
        if child is not None:
            self.gone.append(child)
            child.poll()  # reaped if it has exited

    def failure(self) -> str:
        """What makes the run fail: deaths not made good by a restart."""
        lost = [
            d for d in self.deaths if self.supervision.restart == "never" or d.restarted_t_s is None
        ]
        return "; ".join(d.describe() for d in lost)

    def notes(self) -> list[str]:
        """Deaths that a restart made good."""
        return [d.describe() for d in self.deaths if d.restarted_t_s is not None]


def _unique(processes: list[Child]) -> list[Child]:
    return list({id(p): p for p in processes}.values())


def _last_line(child: Companion) -> str:
    try:
        lines = child.log_tail(1).splitlines()
    except (OSError, AttributeError):
        return ""
    return lines[-1].strip() if lines and not lines[-1].startswith("---") else ""
