"""What a loopback UDP datagram between two processes costs here, for ``formation bench``.

This process and an echo process (``python -m formation.loopback CPU``) swap a
60-byte datagram, both pinned with ``os.sched_setaffinity`` to one core, or
to two cores. Each exchange gives a round trip (from before ``sendto`` to
after the echo's ``recv``) and the time this side's ``sendto`` took: on
loopback the kernel delivers the datagram inside ``sendto`` and wakes the
receiver, so a send to a process asleep on another core pays that wake-up
itself.

How long both sides slept before an exchange matters more than the core
placement: back to back the cores never idle; a lockstep step leaves them
idle for a fraction of a millisecond, a real-time step for up to 10 ms, and
a core that has idled longer wakes more slowly. So each placement is
measured after each of ``IDLE_S``. Figures are medians over the exchanges
after ``WARMUP``.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

PAYLOAD = bytes(60)
IDLE_S = (0.0, 0.001, 0.01)
"""Sleeps before each exchange: none, about a lockstep step's wait, a real-time step."""
ROUNDS_S = 1.0
"""Roughly how long each measurement takes (at most ``MAX_ROUNDS`` exchanges)."""
MAX_ROUNDS = 2000
WARMUP = 20
STOP = b"stop"
TIMEOUT_S = 10.0


@dataclass(frozen=True)
class LoopbackCost:
    placement: str
    """``same core`` or ``two cores``; ``unpinned`` where affinity cannot be set."""
    idle_s: float
    """How long this process slept before each exchange."""
    round_trip_us: float
    """Median round trip."""
    send_us: float
    """Median time of one ``sendto`` to the waiting echo process."""


def measure(cpus: tuple[int, int], idle_s: float) -> LoopbackCost:
    """Exchanges with an echo process on ``cpus[1]``, this process on ``cpus[0]``,
    each after sleeping ``idle_s``."""
    rounds = min(MAX_ROUNDS, int(ROUNDS_S / max(idle_s, 1e-4)))
    pinned = hasattr(os, "sched_setaffinity")
    placement = ("same core" if cpus[0] == cpus[1] else "two cores") if pinned else "unpinned"
    with _pinned(cpus[0] if pinned else None), _echo(cpus[1] if pinned else None) as peer:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(TIMEOUT_S)
        try:
            round_trips, sends = [], []
            for k in range(WARMUP + rounds):
                if idle_s:
                    time.sleep(idle_s)
                started = time.perf_counter_ns()
                sock.sendto(PAYLOAD, peer)
                sent = time.perf_counter_ns()
                sock.recv(len(PAYLOAD))
                back = time.perf_counter_ns()
                if k >= WARMUP:
                    round_trips.append(back - started)
                    sends.append(sent - started)
            sock.sendto(STOP, peer)
        finally:
            sock.close()
    return LoopbackCost(
        placement,
        idle_s,
        float(np.median(round_trips)) / 1000.0,
        float(np.median(sends)) / 1000.0,
    )


def measure_all() -> list[LoopbackCost]:
    """On one core, and on two if there are two to use, after each of ``IDLE_S``."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
    placements = [(cpus[0], cpus[0])] + ([(cpus[0], cpus[1])] if len(cpus) > 1 else [])
    return [measure(p, idle) for p in placements for idle in IDLE_S]


def format_costs(costs: list[LoopbackCost]) -> str:
    lines = [
        "loopback UDP, 60 B, between two processes (medians):",
        f"  {'placement':10} {'idle before':>11} {'round trip us':>14} {'sendto us':>10}",
    ]
    for c in costs:
        idle = "none" if not c.idle_s else f"{c.idle_s * 1000:g} ms"
        lines.append(f"  {c.placement:10} {idle:>11} {c.round_trip_us:>14.1f} {c.send_us:>10.1f}")
    return "\n".join(lines)


@contextlib.contextmanager
def _pinned(cpu: int | None) -> Iterator[None]:
    if cpu is None:
        yield
        return
    previous = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    try:
        yield
    finally:
        os.sched_setaffinity(0, previous)


@contextlib.contextmanager
def _echo(cpu: int | None) -> Iterator[tuple[str, int]]:
    args = [sys.executable, "-m", "formation.loopback", "-1" if cpu is None else str(cpu)]
    with subprocess.Popen(args, stdout=subprocess.PIPE, text=True) as child:
        try:
            assert child.stdout is not None
            yield ("127.0.0.1", int(child.stdout.readline()))
            child.wait(TIMEOUT_S)
        finally:
            if child.poll() is None:
                child.kill()


def echo(cpu: int) -> None:
    """The echo process: print the port, send every datagram back until ``STOP``."""
    if cpu >= 0:
        os.sched_setaffinity(0, {cpu})
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(TIMEOUT_S)
    print(sock.getsockname()[1], flush=True)
    while (received := sock.recvfrom(len(PAYLOAD)))[0] != STOP:
        sock.sendto(*received)


if __name__ == "__main__":
    echo(int(sys.argv[1]))
