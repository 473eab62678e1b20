"""The companion process: the only companion code that touches sockets, signals and clocks.

It talks to its autopilot over the link its settings name (``link_transport``:
by default ``udpout`` to the autopilot's link address, from an ephemeral port,
as the autopilot answers where it was sent from; or ``udp:``, ``tcp:``),
listens for camera packets on its camera address, and runs until SIGINT or
SIGTERM. At exit it writes its counters and latency figures as JSON
(``--stats``): ``camera_to_setpoint_us`` is the time from a reference camera
packet's arrival to the departure of the setpoint computed with it,
``solve_time_us`` the estimator and controller's share of each step,
``core_time_us`` the time spent inside the companion core's calls (camera
and telemetry datagrams in, timers, datagrams out) per setpoint: the step's
whole computation without the sockets, the same code ``formation bench``
times in one process; ``link`` the link's URL and counters (TCP: connections,
refusals, drops, what its stream splitter discarded); ``process`` its start-up
(process start to its first datagram, ``ready_s``, and to its first setpoint)
and its peak resident memory.

Arrival is the kernel's receive timestamp of the datagram (``SO_TIMESTAMPNS``,
read from ``recvmsg``'s ancillary data, on CLOCK_REALTIME), compared with
``time.time_ns()`` just after the setpoint's ``sendto`` returned. So the
figure includes the time the datagram waited in the socket and the process's
wake-up -- in lockstep the camera socket is read only when the step's
telemetry wakes the companion. Where the platform gives no such timestamp, a
datagram is timed when ``recvmsg`` returns instead; ``camera_arrival_stamp``
in the stats says which (``kernel_receive`` or ``recv_return``) and
``camera_arrival_unstamped`` counts the datagrams timed so.
"""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import struct
import sys
import time
from array import array
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import Literal

import numpy as np

from companion.config import CompanionConfig
from companion.core import CompanionCore
from companion.event_loop import serve
from companion.link_transport import (
    LinkOpenError,
    LinkTransport,
    LinkUrlError,
    link_url,
    open_link,
)
from mavlink_dialect.control_pipe import PipeLines
from mavlink_dialect.process_stats import peak_resident_kb, process_age_s
from mavlink_dialect.signing_keys import exposure_warning, signing_timestamp

MAX_DATAGRAM = 65535

SO_TIMESTAMPNS: int | None = getattr(
    socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None
)
"""Linux's socket option (SO_TIMESTAMPNS_OLD, 35 on x86 and arm); Python 3.11 does not name it."""
_TIMESPEC = struct.Struct("@ll")
"""The ``struct timespec`` SO_TIMESTAMPNS_OLD delivers: seconds and nanoseconds, two C longs."""
_ANCILLARY_BYTES = socket.CMSG_SPACE(_TIMESPEC.size)

ArrivalStamp = Literal["kernel_receive", "recv_return"]
Ancillary = Sequence[tuple[int, int, bytes]]


def run_companions(
    runners: list[CompanionRunner],
    stop_check: Callable[[float], bool] | None = None,
    control_fd: int | None = None,
) -> int:
    """Fly one companion or several in this process (a worker: ``companion.event_loop``)
    until SIGINT/SIGTERM or ``stop_check``; each writes its stats as it stops.

    ``control_fd``: a pipe of control lines (``kill SYSID``). Raises CompanionStartError
    if a companion's sockets cannot be opened; those opened are closed again, and no
    stats are written (nothing flew)."""
    wake_r, wake_w = socket.socketpair()
    opened: list[CompanionRunner] = []
    try:
        for sock in (wake_r, wake_w):
            sock.setblocking(False)
        try:
            for runner in runners:
                opened.append(runner)
                runner.open()
        except CompanionStartError:
            for runner in opened:  # nothing flew: no stats that look like a flight
                runner.close(write_stats=False)
            raise
        control = PipeLines(control_fd) if control_fd is not None else None
        with _stop_on_signals(wake_w) as signals:
            serve(list(runners), wake_r, signals, stop_check, control)
        return 0
    finally:
        for runner in opened:
            runner.close()
        for sock in (wake_r, wake_w):
            sock.close()


class CompanionStartError(Exception):
    """The companion cannot start (its camera port is taken, a host does not resolve)."""


@contextlib.contextmanager
def _stop_on_signals(wakeup: socket.socket) -> Iterator[list[int]]:
    received: list[int] = []

    def handler(signum: int, _frame: FrameType | None) -> None:
        received.append(signum)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    previous_fd = signal.set_wakeup_fd(wakeup.fileno(), warn_on_full_buffer=False)
    try:
        yield received
    finally:
        signal.set_wakeup_fd(previous_fd)
        for s, h in previous.items():
            signal.signal(s, h)


def _percentiles(samples: array[int]) -> dict[str, float | int | None]:
    if not samples:
        return {"count": 0, "p50": None, "p99": None, "max": None}
    values = np.frombuffer(samples, dtype=np.int64)
    p50, p99 = np.percentile(values, [50, 99])
    return {"count": len(values), "p50": float(p50), "p99": float(p99), "max": int(values.max())}


def kernel_arrival_ns(ancdata: Ancillary) -> int | None:
    """The kernel's receive time of a datagram (CLOCK_REALTIME, ns) from ``recvmsg``'s
    ancillary data; None if it carries none."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            seconds, nanoseconds = _TIMESPEC.unpack_from(data)
            return int(seconds) * 1_000_000_000 + int(nanoseconds)
    return None


def latency_us(arrival_ns: int, sent_ns: int) -> int | None:
    """Whole microseconds from arrival to departure on the real-time clock; None if
    negative (the clock was stepped between them)."""
    elapsed = sent_ns - arrival_ns
    return elapsed // 1000 if elapsed >= 0 else None


class CameraSocket:
    """The camera's UDP socket: each datagram with its arrival time on CLOCK_REALTIME, ns."""

    def __init__(
        self,
        sock: socket.socket,
        kernel_timestamps: bool = True,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.sock = sock
        self.wall_ns = wall_ns
        self.kernel = kernel_timestamps and _enable_timestamps(sock)
        """The kernel stamps each datagram (else each is timed when ``recvmsg`` returns)."""
        self.unstamped = 0
        """Datagrams timed when ``recvmsg`` returned: no kernel timestamp came with them."""

    @property
    def stamp(self) -> ArrivalStamp:
        return "kernel_receive" if self.kernel else "recv_return"

    def receive(self) -> tuple[bytes, int] | None:
        """The next waiting datagram and its arrival time; None if none is waiting."""
        try:
            data, ancdata, _flags, _peer = self.sock.recvmsg(
                MAX_DATAGRAM, _ANCILLARY_BYTES if self.kernel else 0
            )
        except BlockingIOError:
            return None
        arrived = kernel_arrival_ns(ancdata) if self.kernel else None
        if arrived is None:
            self.unstamped += 1
            arrived = self.wall_ns()
        return data, arrived


def _enable_timestamps(sock: socket.socket) -> bool:
    if SO_TIMESTAMPNS is None:
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        return sock.getsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS) == 1
    except OSError:
        return False


def exposure_warnings(config: CompanionConfig, link_host: str | None) -> list[str]:
    """One line for each of a companion's sockets bound beyond loopback unsigned: the
    camera socket, and the link's (``link_host``: what it binds, ``local_bind_host``;
    a stranger there feeds the companion telemetry it flies by)."""
    who = f"UAV {config.sysid}'s companion"
    host = config.network.camera_listen.host
    warnings = [exposure_warning(who, "camera socket", host, config.signing, "camera")]
    if link_host is not None:
        harm = "feed it telemetry"
        warnings.append(
            exposure_warning(who, "link socket", link_host, config.signing, "companion", harm)
        )
    return [w for w in warnings if w is not None]


class CompanionRunner:
    """One companion's sockets, core and figures; ``run_companions`` flies one or several."""

    def __init__(self, config: CompanionConfig, stats_path: Path | None = None) -> None:
        self.config = config
        self.stats_path = stats_path
        self.camera: CameraSocket | None = None
        key = None
        if config.signing is not None:
            try:
                key = config.signing.load_key()
            except ValueError as exc:
                raise CompanionStartError(str(exc)) from None
        self.core = CompanionCore(
            config,
            solve_clock=time.perf_counter,
            signing_key=key,
            signing_timestamp0=signing_timestamp(round(time.time() * 1e6)),
        )
        try:
            self.url = link_url(config.network)
        except LinkUrlError as exc:
            raise CompanionStartError(f"network.link: {exc}") from exc
        self.link: LinkTransport | None = None
        self.latency_us: array[int] = array("q")
        self.solve_us: array[int] = array("q")
        self.core_us: array[int] = array("q")
        self._core_ns = 0
        """Time inside core calls since the last setpoint went out."""
        self.latency_discarded = 0
        """Latency samples dropped because the real-time clock stepped back."""
        self.send_errors = 0
        self._setpoints_seen = 0
        self.ready_s: float | None = None
        """Process start to its first datagram out (imports done, sockets open)."""
        self.closed = False
        """Closed: its stats written (or not, if killed) and its sockets closed."""
        self.first_setpoint_s: float | None = None
        """Process start to its first setpoint (in lockstep: once the plant steps, which
        waits for every companion)."""

    def open(self) -> None:
        """Bind the camera socket and open the link (CompanionStartError if either fails),
        and warn of each one bound beyond loopback unsigned."""
        net = self.config.network
        camera = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        camera.setblocking(False)
        try:
            camera.bind((net.camera_listen.host, net.camera_listen.port))
        except OSError as exc:
            camera.close()
            raise CompanionStartError(
                f"UAV {self.config.sysid}: cannot bind udp "
                f"{net.camera_listen.host}:{net.camera_listen.port}: {exc.strerror}"
            ) from exc
        self.camera = CameraSocket(camera)
        try:
            self.link = open_link(self.url, time.monotonic())
        except LinkOpenError as exc:
            raise CompanionStartError(f"UAV {self.config.sysid}: {exc}") from exc
        for warning in exposure_warnings(self.config, self.link.bound_host):
            print(f"formation companion: {warning}", file=sys.stderr, flush=True)

    def close(self, write_stats: bool = True) -> None:
        """Write the stats (unless told not to: a companion killed in a worker writes none,
        as a killed process does not) and close the sockets; once."""
        if self.closed:
            return
        self.closed = True
        if write_stats:
            self._write_stats()
        if self.link is not None:
            self.link.close()
        if self.camera is not None:
            self.camera.sock.close()

    # -- the event loop's calls (companion.event_loop.serve) ---------------------------

    def watched(self) -> list[socket.socket]:
        """The sockets that wake this companion, besides its link's (``link_registration``).

        In lockstep the plant sends a step's camera frame before its telemetry, so waking
        for the telemetry alone, and reading the camera socket then, is enough -- and
        halves the wake-ups per step."""
        assert self.camera is not None
        return [] if self.config.lockstep else [self.camera.sock]

    def link_registration(self) -> tuple[int, int] | None:
        """The link's socket and poll events now (a TCP link's socket comes and goes)."""
        assert self.link is not None
        return self.link.poll_registration()

    def service_timers(self, clock: Callable[[], float]) -> float | None:
        """Run every timer that is due (the link's, then the core's); the next one's time."""
        link, core = self.link, self.core
        assert link is not None
        while True:
            now = clock()
            link_due = link.next_timer_s()
            if link_due is not None and link_due <= now:
                link.handle_timer(now)
                continue
            due = core.next_timer_s()
            if due is not None and due <= now:
                started = time.perf_counter_ns()
                core.handle_timer(now)
                self._core_ns += time.perf_counter_ns() - started
                self._send(link, None)
                continue
            if link_due is not None:
                due = link_due if due is None else min(due, link_due)
            return due

    def on_ready(self, ready: set[int], link_fd: int, clock: Callable[[], float]) -> None:
        """Read what the poll found waiting: camera datagrams, then the link's."""
        link, camera, core = self.link, self.camera, self.core
        assert link is not None and camera is not None
        camera_in_ns = None
        if camera.sock.fileno() in ready:
            camera_in_ns = self._drain_camera(camera)
            self._send(link, camera_in_ns)
        while link_fd in ready:
            data = link.receive(clock())
            if data is None:
                break
            # Camera first, before every telemetry datagram: in lockstep the plant
            # sends a step's frame before its telemetry, and the next step's pair
            # can arrive while this loop is still answering the previous one.
            camera_in_ns = self._drain_camera(camera) or camera_in_ns
            started = time.perf_counter_ns()
            core.receive_link(data, clock())
            self._core_ns += time.perf_counter_ns() - started
            self._send(link, camera_in_ns)

    def _drain_camera(self, camera: CameraSocket) -> int | None:
        """Read every waiting camera datagram; the arrival time of the last reference one."""
        arrived: int | None = None
        while (received := camera.receive()) is not None:
            data, arrival_ns = received
            started = time.perf_counter_ns()
            used = self.core.receive_camera(data, time.monotonic())
            self._core_ns += time.perf_counter_ns() - started
            if used:
                arrived = arrival_ns
        return arrived

    def _send(self, link: LinkTransport, camera_in_ns: int | None) -> None:
        started = time.perf_counter_ns()
        outgoing = self.core.take_outgoing()
        self._core_ns += time.perf_counter_ns() - started
        now = time.monotonic() if outgoing else 0.0
        for datagram in outgoing:
            if not link.send(datagram, now):
                self.send_errors += 1
        if outgoing and self.ready_s is None:
            self.ready_s = process_age_s()
        if self.core.setpoints_sent != self._setpoints_seen:
            if self.first_setpoint_s is None:
                self.first_setpoint_s = process_age_s()
            self._setpoints_seen = self.core.setpoints_sent
            self.solve_us.append(self.core.last_solve_time_us)
            self.core_us.append(self._core_ns // 1000)
            self._core_ns = 0
            if camera_in_ns is not None:
                latency = latency_us(camera_in_ns, time.time_ns())
                if latency is None:
                    self.latency_discarded += 1
                else:
                    self.latency_us.append(latency)

    def _write_stats(self) -> None:
        if self.stats_path is None:
            return
        stats = {
            **self.core.counters_dict(),
            "send_errors": self.send_errors,
            "camera_to_setpoint_us": _percentiles(self.latency_us),
            "camera_arrival_stamp": self.camera.stamp if self.camera else None,
            "camera_arrival_unstamped": self.camera.unstamped if self.camera else 0,
            "camera_latency_discarded": self.latency_discarded,
            "solve_time_us": _percentiles(self.solve_us),
            "core_time_us": _percentiles(self.core_us),
            "link": self.link.stats() if self.link is not None else {"url": str(self.url)},
            "process": {
                "ready_s": self.ready_s,
                "first_setpoint_s": self.first_setpoint_s,
                "peak_resident_kb": peak_resident_kb(),
            },
        }
        self.stats_path.parent.mkdir(parents=True, exist_ok=True)
        self.stats_path.write_text(json.dumps(stats, indent=2) + "\n")
