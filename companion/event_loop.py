"""One event loop for one or several companions in a process.

``formation companion --uav SYSID`` serves one companion; ``--uavs SYSID ...`` (a
*worker*, as ``formation run --companions-per-process K`` starts) serves several
in one process, each with its own camera socket, link, system id, core and stats:
what crosses the wire is what one process per UAV sends. The loop polls every
companion's sockets at once, runs each one's due timers, and hands each what
arrived for it, in the order of ``runners``.

A worker also reads control lines on its standard input, from ``formation run``:
``kill SYSID`` drops that companion at once -- its sockets close and it writes no
stats, as a SIGKILLed process would not -- while the others fly on. A worker is one
process: should it die, its companions die together.
"""

from __future__ import annotations

import contextlib
import select
import socket
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from mavlink_dialect.control_pipe import PipeLines

if TYPE_CHECKING:
    from companion.runner import CompanionRunner

STOP_CHECK_PERIOD_S = 1.0


def kill_target(line: str) -> int | None:
    """The system id a ``kill SYSID`` control line names; None for any other line."""
    words = line.split()
    if len(words) == 2 and words[0] == "kill" and words[1].isascii() and words[1].isdecimal():
        return int(words[1])
    return None


class _Registrations:
    """Which companion each polled socket belongs to; links' sockets come and go."""

    def __init__(self, poller: select.poll) -> None:
        self.poller = poller
        self.owner: dict[int, CompanionRunner] = {}
        self.link: dict[int, tuple[int, int] | None] = {}
        """Per companion (``id``): its link's registration now."""

    def add(self, runner: CompanionRunner) -> None:
        for sock in runner.watched():
            self.poller.register(sock, select.POLLIN)
            self.owner[sock.fileno()] = runner
        self.link[id(runner)] = None
        self.refresh(runner)

    def refresh(self, runner: CompanionRunner) -> None:
        wanted = runner.link_registration()
        registered = self.link[id(runner)]
        if wanted == registered:
            return
        if registered is not None and self.owner.get(registered[0]) is runner:
            # only its own: a closed socket's number may already be another's
            self.poller.unregister(registered[0])
            del self.owner[registered[0]]
        if wanted is not None:
            self.poller.register(*wanted)
            self.owner[wanted[0]] = runner
        self.link[id(runner)] = wanted

    def link_fd(self, runner: CompanionRunner) -> int:
        registered = self.link[id(runner)]
        return -1 if registered is None else registered[0]

    def remove(self, runner: CompanionRunner) -> None:
        for fd in [fd for fd, owner in self.owner.items() if owner is runner]:
            self.poller.unregister(fd)
            del self.owner[fd]
        self.link.pop(id(runner), None)


def serve(
    runners: list[CompanionRunner],
    wake: socket.socket,
    signals: list[int],
    stop_check: Callable[[float], bool] | None,
    control: PipeLines | None = None,
    clock: Callable[[], float] | None = None,
) -> None:
    """Fly ``runners`` (opened) until a signal arrives, ``stop_check(now)`` is True, or
    every one has been killed; ``runners`` is left holding those still flying."""
    clock = clock or time.monotonic
    poller = select.poll()
    poller.register(wake, select.POLLIN)
    if control is not None:
        poller.register(control.fd, select.POLLIN)
    registrations = _Registrations(poller)
    for runner in runners:
        registrations.add(runner)
    while not signals and runners:
        now = clock()
        if stop_check is not None and stop_check(now):
            return
        due: float | None = None
        for runner in runners:
            registrations.refresh(runner)
            runner_due = runner.service_timers(clock)
            registrations.refresh(runner)
            if runner_due is not None:
                due = runner_due if due is None else min(due, runner_due)
        now = clock()
        if stop_check is not None:
            check_s = now + STOP_CHECK_PERIOD_S
            due = check_s if due is None else min(due, check_s)
        timeout_ms = None if due is None else max(0.0, (due - now) * 1000.0)
        ready = {fd for fd, _ in poller.poll(timeout_ms)}
        woken = {id(r) for fd in ready if (r := registrations.owner.get(fd)) is not None}
        for runner in runners:
            if id(runner) in woken:
                runner.on_ready(ready, registrations.link_fd(runner), clock)
        if wake.fileno() in ready:
            with contextlib.suppress(BlockingIOError):
                wake.recv(64)
        if control is not None and control.fd in ready:
            _obey(control, runners, registrations, poller)


def _obey(
    control: PipeLines,
    runners: list[CompanionRunner],
    registrations: _Registrations,
    poller: select.poll,
) -> None:
    for line in control.read():
        sysid = kill_target(line)
        for runner in [r for r in runners if r.config.sysid == sysid]:
            registrations.remove(runner)
            runners.remove(runner)
            runner.close(write_stats=False)
    if control.closed:
        poller.unregister(control.fd)
