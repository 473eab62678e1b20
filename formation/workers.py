"""Several UAVs' companions in one process: ``formation run --companions-per-process``.

A scale run starts a few *workers* (``formation companion --uavs ...``) instead of
a process per UAV: one import and one interpreter's memory per worker, not per UAV,
and fewer processes to wake each step. Each companion in a worker keeps its own
sockets, ports, system id, core and stats file (``companion.event_loop``), so what
crosses the wire is what one process per UAV sends.

``auto`` (the default): one process per UAV up to ``AUTO_WORKERS_ABOVE_UAVS``
companions; above that about one worker per core. The supervisor sees each
companion of a worker as a ``WorkerMember``: a scripted ``companion_kill`` drops
just that companion (``kill SYSID`` on the worker's control pipe); a restart,
scripted or after a death, starts that UAV again as a process of its own. A
worker that dies takes its companions with it: each is an unplanned death.
"""

from __future__ import annotations

import math
import os
import signal
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:  # formation.cli imports this module for every subcommand: keep it light
    from formation.processes import Child

AUTO_WORKERS_ABOVE_UAVS = 16
"""``auto`` keeps one process per UAV for up to this many companions."""

PerProcess = int | Literal["auto"]


def parse_per_process(text: str) -> PerProcess:
    """``--companions-per-process``: a whole number >= 1 or ``auto``."""
    if text == "auto":
        return "auto"
    if not (text.isascii() and text.isdecimal()) or int(text) < 1:
        raise ValueError(f"expected a whole number >= 1 or 'auto', got {text!r}")
    return int(text)


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity: taskset, a container's
    cpuset), not every core of the host."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def per_process(choice: PerProcess, companions: int, cores: int | None = None) -> int:
    """How many companions each process hosts (never more than there are); ``auto``
    spreads them over ``cores`` (default: the usable cores)."""
    if choice != "auto":
        return max(1, min(choice, companions))
    if companions <= AUTO_WORKERS_ABOVE_UAVS:
        return 1
    return math.ceil(companions / max(1, cores or usable_cores()))


def groups(sysids: list[int], size: int) -> list[list[int]]:
    """``sysids`` in order, in groups of ``size`` (the last may be smaller)."""
    return [sysids[i : i + size] for i in range(0, len(sysids), size)]


class WorkerMember:
    """One companion of a worker process, as the supervisor sees a companion process."""

    def __init__(self, worker: Child, sysid: int) -> None:
        self.worker = worker
        self.sysid = sysid
        self.name = f"companion-{sysid}"
        self.killed = False

    @property
    def process(self) -> Child:
        return self.worker

    def poll(self) -> int | None:
        """The worker's exit status; SIGKILL's once this companion was killed in it."""
        return -signal.SIGKILL if self.killed else self.worker.poll()

    def kill(self) -> None:
        """Drop this companion in its worker, as SIGKILL would drop its process."""
        self.worker.send(f"kill {self.sysid}")
        self.killed = True

    def log_tail(self, lines: int = 5) -> str:
        return self.worker.log_tail(lines)
