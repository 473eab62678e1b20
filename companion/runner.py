"""The companion process: the only companion code that touches sockets, signals and clocks.

It sends to the autopilot's link address from an ephemeral port (MAVLink's
``udpout``: the autopilot answers where it was sent from), listens for camera
packets on its camera address, and runs until SIGINT or SIGTERM. At exit it
writes its counters and latency figures as JSON (``--stats``):
``camera_to_setpoint_us`` is the time from a reference camera packet's
arrival to the departure of the setpoint computed with it, and
``solve_time_us`` the estimator and controller's share of each step.
"""

from __future__ import annotations

import contextlib
import json
import select
import signal
import socket
import time
from array import array
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType

import numpy as np

from companion.config import CompanionConfig
from companion.core import CompanionCore

MAX_DATAGRAM = 65535
STOP_CHECK_PERIOD_S = 1.0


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


class CompanionRunner:
    def __init__(
        self,
        config: CompanionConfig,
        stats_path: Path | None = None,
        stop_check: Callable[[float], bool] | None = None,
    ) -> None:
        self.config = config
        self.stats_path = stats_path
        self.stop_check = stop_check
        """Asked at least once a second with the clock: True stops the companion."""
        self.core = CompanionCore(config, solve_clock=time.perf_counter)
        net = config.network
        try:
            self.autopilot = (socket.gethostbyname(net.autopilot.host), net.autopilot.port)
        except OSError as exc:
            raise CompanionStartError(f"cannot resolve host {net.autopilot.host!r}: {exc}") from exc
        self.latency_us: array[int] = array("q")
        self.solve_us: array[int] = array("q")
        self.send_errors = 0
        self._setpoints_seen = 0

    def run(self) -> int:
        net = self.config.network
        link = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        camera = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        wake_r, wake_w = socket.socketpair()
        try:
            for sock in (link, camera, wake_r, wake_w):
                sock.setblocking(False)
            try:
                camera.bind((net.camera_listen.host, net.camera_listen.port))
            except OSError as exc:
                raise CompanionStartError(
                    f"cannot bind udp {net.camera_listen.host}:{net.camera_listen.port}: "
                    f"{exc.strerror}"
                ) from exc
            link.bind(("0.0.0.0", 0))
            with _stop_on_signals(wake_w) as signals:
                self._loop(link, camera, wake_r, signals)
            return 0
        finally:
            self._write_stats()
            for sock in (link, camera, wake_r, wake_w):
                sock.close()

    def _loop(
        self,
        link: socket.socket,
        camera: socket.socket,
        wake: socket.socket,
        signals: list[int],
    ) -> None:
        core = self.core
        poller = select.poll()
        # In lockstep the plant sends a step's camera frame before its telemetry, so
        # waking for the telemetry alone, and reading the camera socket then, is
        # enough -- and halves the wake-ups per step.
        watched = (link, wake) if self.config.lockstep else (camera, link, wake)
        for sock in watched:
            poller.register(sock, select.POLLIN)
        camera_fd, link_fd = camera.fileno(), link.fileno()
        clock = time.monotonic
        while not signals:
            now = clock()
            if self.stop_check is not None and self.stop_check(now):
                return
            due = core.next_timer_s()
            if due is not None and due <= now:
                core.handle_timer(now)
                self._send(link, None)
                continue
            if self.stop_check is not None:
                due = min(due, now + STOP_CHECK_PERIOD_S) if due is not None else now + 1.0
            timeout_ms = None if due is None else max(0.0, (due - now) * 1000.0)
            ready = {fd for fd, _ in poller.poll(timeout_ms)}
            camera_in_ns = None
            if camera_fd in ready:
                camera_in_ns = self._drain_camera(camera)
                self._send(link, camera_in_ns)
            while link_fd in ready:
                try:
                    data = link.recv(MAX_DATAGRAM)
                except BlockingIOError:
                    break
                # Camera first, before every telemetry datagram: in lockstep the plant
                # sends a step's frame before its telemetry, and the next step's pair
                # can arrive while this loop is still answering the previous one.
                camera_in_ns = self._drain_camera(camera) or camera_in_ns
                core.receive_link(data, clock())
                self._send(link, camera_in_ns)
            if len(ready - {camera_fd, link_fd}):
                with contextlib.suppress(BlockingIOError):
                    wake.recv(64)

    def _drain_camera(self, camera: socket.socket) -> int | None:
        """Read every waiting camera datagram; the arrival time of the last reference one."""
        arrived: int | None = None
        while True:
            try:
                data = camera.recv(MAX_DATAGRAM)
            except BlockingIOError:
                return arrived
            now_ns = time.perf_counter_ns()
            if self.core.receive_camera(data, time.monotonic()):
                arrived = now_ns

    def _send(self, link: socket.socket, camera_in_ns: int | None) -> None:
        for datagram in self.core.take_outgoing():
            try:
                link.sendto(datagram, self.autopilot)
            except OSError:
                self.send_errors += 1
        if self.core.setpoints_sent != self._setpoints_seen:
            self._setpoints_seen = self.core.setpoints_sent
            self.solve_us.append(self.core.last_solve_time_us)
            if camera_in_ns is not None:
                self.latency_us.append((time.perf_counter_ns() - camera_in_ns) // 1000)

    def _write_stats(self) -> None:
        if self.stats_path is None:
            return
        stats = {
            **self.core.counters_dict(),
            "send_errors": self.send_errors,
            "camera_to_setpoint_us": _percentiles(self.latency_us),
            "solve_time_us": _percentiles(self.solve_us),
        }
        self.stats_path.parent.mkdir(parents=True, exist_ok=True)
        self.stats_path.write_text(json.dumps(stats, indent=2) + "\n")
