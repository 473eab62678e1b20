"""The plant process: the only code of the plant that touches sockets, signals and clocks.

It binds one UDP socket per vehicle (its companion link), serves that link
on TCP too for the vehicles with ``tcp`` set (``tcp_link``), sends camera
streams from one more UDP socket, and optionally talks to a ground station
(``udpout``: it sends to the station and takes its replies on the same
socket). It waits for the expected companions, then steps the core in
lockstep or in real time until the scenario's duration or SIGINT/SIGTERM,
and always closes its records.

Supervised (``formation run`` passes ``--supervised``), it also prints the
core's process events as ``event KIND uav=SYSID t=SECONDS`` lines beside its
progress lines, and reads lines from its standard input: ``died SYSID
[RESTART_AFTER_S]`` says that a companion died (the core stops waiting for it
at once and, with a delay, announces its restart that much simulation time
later). In lockstep a restarted companion is waited for, as at start-up,
before the plant steps on.
"""

from __future__ import annotations

import contextlib
import select
import signal
import socket
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TextIO

from mavlink_dialect.config_base import Address
from mavlink_dialect.control_pipe import PipeLines
from mavlink_dialect.process_stats import peak_resident_kb, process_age_s
from mavlink_dialect.signing_keys import exposure_warning, is_loopback
from sitl_plant.clock import LockstepGate, RealTimePacer
from sitl_plant.config import PlantConfig, load_signing_keys
from sitl_plant.core import Channel, PlantCore
from sitl_plant.destinations import ResolvedAddresses
from sitl_plant.peer_policy import CompanionAddress
from sitl_plant.records import RunRecords
from sitl_plant.tcp_link import TcpLinkError, TcpLinks

MAX_DATAGRAM = 65535
PROGRESS_PERIOD_S = 0.5
MAX_RESTART_DELAY_S = 86400.0
KEEPALIVE_S = 0.5
"""While waiting for a restarted companion, the others get their telemetry again this
often (a companion announces itself after 1 s without: see ``PlantCore.keepalive``)."""


class PlantStartError(Exception):
    """The plant cannot start (a port is taken, a host does not resolve)."""


def _gcs_bind(gcs_to: tuple[str, int]) -> tuple[str, int]:
    """The ground-station socket's own address (any port): loopback for a station on this
    machine, else every interface (it must reach the station)."""
    return ("127.0.0.1" if is_loopback(gcs_to[0]) else "0.0.0.0", 0)


def _udp_socket(bind: Address | tuple[str, int] | None) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    if bind is not None:
        host, port = (bind.host, bind.port) if isinstance(bind, Address) else bind
        try:
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            raise PlantStartError(f"cannot bind udp {host}:{port}: {exc.strerror}") from exc
    return sock


def _resolve(address: Address) -> tuple[str, int]:
    try:
        return socket.gethostbyname(address.host), address.port
    except OSError as exc:
        raise PlantStartError(f"cannot resolve host {address.host!r}: {exc}") from exc


@dataclass
class _Sockets:
    links: list[socket.socket]
    camera: socket.socket
    gcs: socket.socket | None

    def all(self) -> list[socket.socket]:
        return [*self.links, self.camera, *([self.gcs] if self.gcs else [])]

    def close(self) -> None:
        for sock in self.all():
            sock.close()


@contextlib.contextmanager
def _stop_on_signals(wakeup: socket.socket) -> Iterator[list[int]]:
    """Turn SIGINT/SIGTERM into a flag and a byte on ``wakeup`` (which wakes poll)."""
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


class PlantRunner:
    """Runs one ``PlantCore`` on real sockets and the wall clock."""

    def __init__(
        self,
        config: PlantConfig,
        out_dir: Path,
        lockstep: bool,
        *,
        progress: TextIO | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        stop_check: Callable[[float], bool] | None = None,
        control_fd: int | None = None,
        resolve: Callable[[str], str] = socket.gethostbyname,
    ) -> None:
        self.config = config
        self.out_dir = out_dir
        self.lockstep = lockstep
        self.progress = progress
        self.monotonic = monotonic
        self.stop_check = stop_check
        """Asked about once per step with the wall time: True stops the run (e.g. orphaned)."""
        self.control_fd = control_fd
        """Where supervision lines come from (``formation run``'s pipe), if supervised."""
        self.control: PipeLines | None = None
        try:
            keys = load_signing_keys(config)
        except ValueError as exc:
            raise PlantStartError(str(exc)) from None
        self.core = PlantCore(
            config,
            boot_unix_us=round(time.time() * 1e6),
            signing_keys=keys,
            signing_clock_us=lambda: time.time_ns() // 1000,
        )
        self.peers: list[tuple[str, int] | None] = [None] * len(config.vehicles)
        self.camera_to = ResolvedAddresses([v.camera_to for v in config.vehicles], resolve)
        """Resolved once the companions are heard (in docker compose a companion's name
        resolves only once its container runs), and again while the run goes on."""
        self.gcs_to = _resolve(config.gcs) if config.gcs else None
        self.counters = {
            "send_errors": 0,
            "receive_errors": 0,
            "datagrams_from_dead_companions": 0,
            "link_datagrams_from_other_senders": 0,
        }
        self._given_up: set[int] = set()
        """Restarted companions not heard in time: no longer waited for."""
        self.rejoin_waits_s: list[float] = []
        """Wall time of each lockstep wait for a restarted companion (its process start)."""
        self._dead_peers: dict[int, tuple[str, int] | None] = {}
        """Where each dead companion sent from: a restarted one sends from elsewhere."""
        self.companion_addresses = [
            CompanionAddress(
                signed=v.signing is not None and "companion" in v.signing.links,
                silence_s=v.setpoint_timeout_s,
                pinned=v.companion_address is not None,
            )
            for v in config.vehicles
        ]
        """Whom each vehicle's UDP link takes for its companion (sitl_plant/peer_policy.py)."""
        self._pinned = [i for i, v in enumerate(config.vehicles) if v.companion_address is not None]
        """The vehicles with a configured companion address, in ``companion_to``'s order."""
        self.companion_to = ResolvedAddresses(
            [a for v in config.vehicles if (a := v.companion_address) is not None], resolve
        )
        """Their addresses, looked up again every second from the start (a name may not
        resolve yet, in docker compose before its container runs, or move)."""
        for k in self.companion_to.start(self.monotonic(), strict=False):
            self._configure_companion(k)
        self.tcp: TcpLinks | None = None

    def run(self) -> int:
        for vehicle in self.config.vehicles:
            binds = [("link", vehicle.link.host)]
            if vehicle.tcp is not None:
                binds.append(("TCP link", vehicle.tcp.host))
            for what, host in binds:
                warning = exposure_warning(
                    f"UAV {vehicle.sysid}", what, host, vehicle.signing, "companion"
                )
                if warning:
                    print(f"formation plant: {warning}", file=sys.stderr, flush=True)
        for k, resolved in enumerate(self.companion_to.resolved):
            if resolved is None:
                vehicle = self.config.vehicles[self._pinned[k]]
                print(
                    f"formation plant: UAV {vehicle.sysid}: companion_address: host "
                    f"{self.companion_to.addresses[k].host!r} does not resolve yet; its link "
                    "takes nothing until it does (looked up again every second)",
                    file=sys.stderr,
                    flush=True,
                )
        if self.gcs_to is not None:
            host = _gcs_bind(self.gcs_to)[0]
            first = self.config.vehicles[0].signing if self.config.vehicles else None
            warning = exposure_warning("the plant", "ground-station socket", host, first, "gcs")
            if warning:
                print(f"formation plant: {warning}", file=sys.stderr, flush=True)
        sockets = _Sockets(
            links=[],
            camera=_udp_socket(None),
            gcs=_udp_socket(_gcs_bind(self.gcs_to)) if self.gcs_to else None,
        )
        wake_r, wake_w = socket.socketpair()
        wake_r.setblocking(False)
        wake_w.setblocking(False)
        records: RunRecords | None = None
        try:
            for vehicle in self.config.vehicles:
                sockets.links.append(_udp_socket(vehicle.link))
            try:
                self.tcp = TcpLinks(
                    self.config.vehicles,
                    lambda i, host: self.companion_addresses[i].admits_host(host),
                )
            except TcpLinkError as exc:
                raise PlantStartError(str(exc)) from exc
            records = RunRecords(self.out_dir)
            with _stop_on_signals(wake_w) as signals:
                return self._loop(sockets, wake_r, records, signals)
        finally:
            if records is not None:
                records.close(self.core, {"runner": self._summary()})
            sockets.close()
            if self.tcp is not None:
                self.tcp.close()
            wake_r.close()
            wake_w.close()

    # -- loop ---------------------------------------------------------------------

    def _stopping(self, signals: list[int]) -> bool:
        if self.stop_check is not None and self.stop_check(self.monotonic()):
            signals.append(signal.SIGTERM)
        return bool(signals)

    def _loop(
        self, sockets: _Sockets, wake: socket.socket, records: RunRecords, signals: list[int]
    ) -> int:
        poller = select.poll()
        fds = {}
        for i, sock in enumerate(sockets.links):
            poller.register(sock, select.POLLIN)
            fds[sock.fileno()] = ("link", i, sock)
        if sockets.gcs is not None:
            poller.register(sockets.gcs, select.POLLIN)
            fds[sockets.gcs.fileno()] = ("gcs", 0, sockets.gcs)
        poller.register(wake, select.POLLIN)
        tcp = self.tcp
        assert tcp is not None
        tcp.attach(poller)
        if self.control_fd is not None:
            self.control = PipeLines(self.control_fd)
            poller.register(self.control_fd, select.POLLIN)
        core = self.core

        pinned = bool(self._pinned)

        def pump(timeout_s: float) -> None:
            if pinned:  # nothing to look up (and no clock read) without companion_address
                self._follow_companion_addresses()
            for fd, _ in poller.poll(max(0.0, timeout_s) * 1000.0):
                entry = fds.get(fd)
                if fd == self.control_fd:
                    if not self._read_control():
                        poller.unregister(fd)  # the supervisor is gone: its pipe is closed
                    continue
                if tcp.handles(fd):
                    tcp.on_ready(fd, core.receive_link)
                    continue
                if entry is None:
                    with contextlib.suppress(BlockingIOError):
                        wake.recv(64)
                    continue
                self._drain(entry[0], entry[1], entry[2])
            self._send_all(sockets)

        self._wait_for_companions(pump, signals)
        if signals:
            return 0
        try:
            self.camera_to.start(self.monotonic())
        except OSError as exc:
            raise PlantStartError(f"cannot resolve a companion's camera host: {exc}") from exc
        core.start()
        self._send_all(sockets)
        self._announce_events()
        self.wall_start_s = self.monotonic()
        self.first_step_process_age_s = process_age_s()
        last_progress = self.wall_start_s
        total = self.config.steps
        gate = LockstepGate(self.config.lockstep.step_timeout_s)
        self.pacer = RealTimePacer(self.config.dt_s, self.wall_start_s)
        while core.step_index < total and not self._stopping(signals):
            if self.lockstep:
                self._wait_for_rejoin(pump, signals)
                gate.begin_step(self.monotonic())
                while (wait := gate.wait_s(core.lockstep_pending(), self.monotonic())) is not None:
                    pump(wait)
                    if signals:
                        break
                now = self.monotonic()
                pending = core.lockstep_pending()
                if gate.timed_out(pending, now):
                    core.mark_missed(pending)
            else:
                while (wait := self.pacer.wait_s(self.monotonic())) > 0 and not signals:
                    pump(wait)
                pump(0.0)
                self.pacer.stepped(self.monotonic())
            if signals:
                break
            core.step()
            self.camera_to.refresh(self.monotonic())
            self._send_all(sockets)
            self._announce_events()
            records.drain(core)
            now = self.monotonic()
            if self.progress is not None and now - last_progress >= PROGRESS_PERIOD_S:
                last_progress = now
                self._report_progress(now)
        self.wall_end_s = self.monotonic()
        if self.progress is not None:
            self._report_progress(self.wall_end_s)
        return 0

    def _wait_for_companions(self, pump: Callable[[float], None], signals: list[int]) -> None:
        expected = [i for i, v in enumerate(self.config.vehicles) if v.expects_companion]
        deadline = self.monotonic() + self.config.lockstep.startup_timeout_s
        while not self._stopping(signals):
            missing = [
                i for i in expected if not self.core.peer_heard[i] and i not in self.core.dead
            ]  # a companion that died while starting is not waited for
            if not missing:
                return
            remaining = deadline - self.monotonic()
            if remaining <= 0:
                sysids = ", ".join(str(self.config.vehicles[i].sysid) for i in missing)
                print(
                    f"plant: no companion heard for UAV {sysids} within "
                    f"{self.config.lockstep.startup_timeout_s:g} s; starting without",
                    file=sys.stderr,
                )
                return
            pump(min(remaining, 0.1))

    def _wait_for_rejoin(self, pump: Callable[[float], None], signals: list[int]) -> None:
        """Lockstep: a restarted companion joins at the step of its restart in every run."""
        waiting = [i for i in self.core.rejoin_pending() if i not in self._given_up]
        if not waiting:
            return
        started = self.monotonic()
        deadline = started + self.config.lockstep.startup_timeout_s
        next_keepalive = started + KEEPALIVE_S
        try:
            while not self._stopping(signals):
                waiting = [i for i in self.core.rejoin_pending() if i not in self._given_up]
                if not waiting:
                    return
                if self.monotonic() >= deadline:
                    sysids = ", ".join(str(self.config.vehicles[i].sysid) for i in waiting)
                    print(
                        f"plant: restarted companion of UAV {sysids} not heard within "
                        f"{self.config.lockstep.startup_timeout_s:g} s; going on without",
                        file=sys.stderr,
                    )
                    self._given_up.update(waiting)
                    return
                if self.monotonic() >= next_keepalive:
                    next_keepalive = self.monotonic() + KEEPALIVE_S
                    self.core.keepalive()
                pump(min(deadline - self.monotonic(), 0.1))
        finally:
            self.rejoin_waits_s.append(self.monotonic() - started)

    # -- supervision --------------------------------------------------------------

    def _read_control(self) -> bool:
        """Supervision lines on the control pipe; False at its end."""
        assert self.control is not None
        for line in self.control.read():
            self._control(line.split())
        return not self.control.closed

    def _control(self, words: list[str]) -> None:
        by_sysid = {v.sysid: i for i, v in enumerate(self.config.vehicles)}
        try:
            if not words or words[0] != "died" or len(words) not in (2, 3):
                raise ValueError("expected 'died SYSID [RESTART_AFTER_S]'")
            index = by_sysid[int(words[1])]
            delay = float(words[2]) if len(words) == 3 else None
            if delay is not None and not 0 <= delay <= MAX_RESTART_DELAY_S:
                raise ValueError(f"restart delay must be within 0..{MAX_RESTART_DELAY_S:g} s")
        except (ValueError, KeyError) as exc:
            print(f"plant: control line {' '.join(words)!r} ignored: {exc}", file=sys.stderr)
            return
        self.core.companion_died(index, delay)
        self._mute_dead(index)
        self._given_up.discard(index)
        if self.progress is not None:
            t = self.core.time_s
            print(f"event companion_died uav={words[1]} t={t:.3f}", file=self.progress, flush=True)

    def _announce_events(self) -> None:
        for event in self.core.take_process_events():
            self._given_up.discard(event.index)
            if event.kind == "companion_kill":
                self._mute_dead(event.index)
            if self.progress is not None:
                sysid = self.config.vehicles[event.index].sysid
                t = event.step * self.config.dt_s
                print(f"event {event.kind} uav={sysid} t={t:.3f}", file=self.progress, flush=True)

    def _mute_dead(self, index: int) -> None:
        """What a dead companion still sends, until its SIGKILL lands, is not the new one's
        (but a configured address is the new one's too: it binds it once the old is gone)."""
        if not self.companion_addresses[index].pinned:
            self._dead_peers[index] = self.peers[index]
        self.companion_addresses[index].forget()
        if self.tcp is not None:
            self.tcp.companion_died(index)

    def _follow_companion_addresses(self) -> None:
        """Look the configured companion addresses up again when it is time to."""
        for k in self.companion_to.refresh(self.monotonic()):
            self._configure_companion(k)

    def _configure_companion(self, k: int) -> None:
        """The ``k``-th configured companion address resolved (again): its link takes
        and streams to that address from now on (before the companion speaks)."""
        index, address = self._pinned[k], self.companion_to[k]
        assert address is not None
        self.companion_addresses[index].configure(address)
        self.peers[index] = address
        self.core.open_link(index)

    # -- sockets ------------------------------------------------------------------

    def _drain(self, kind: str, index: int, sock: socket.socket) -> None:
        core = self.core
        while True:
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return
            except OSError:
                self.counters["receive_errors"] += 1
                return
            if kind == "link":
                if addr == self._dead_peers.get(index):
                    self.counters["datagrams_from_dead_companions"] += 1
                    continue  # still talking until its SIGKILL lands: never the new one
                address = self.companion_addresses[index]
                if not address.admits(addr, core.time_s):
                    self.counters["link_datagrams_from_other_senders"] += 1
                    continue
                if core.receive_link(index, data):
                    address.heard(addr, core.time_s)
                    self.peers[index] = addr
            else:
                core.receive_gcs(data)

    def _send_all(self, sockets: _Sockets) -> None:
        for datagram in self.core.take_outgoing():
            try:
                if datagram.channel is Channel.LINK:
                    if self.tcp is not None:
                        self.tcp.send(datagram.index, datagram.data)
                    peer = self.peers[datagram.index]
                    if peer is not None:
                        sockets.links[datagram.index].sendto(datagram.data, peer)
                elif datagram.channel is Channel.CAMERA:
                    camera_to = self.camera_to[datagram.index]
                    if camera_to is not None:  # always: its start is strict
                        sockets.camera.sendto(datagram.data, camera_to)
                elif sockets.gcs is not None and self.gcs_to is not None:
                    sockets.gcs.sendto(datagram.data, self.gcs_to)
            except OSError:
                self.counters["send_errors"] += 1

    # -- reporting ----------------------------------------------------------------

    def _summary(self) -> dict[str, object]:
        start = getattr(self, "wall_start_s", None)
        end = getattr(self, "wall_end_s", None) or self.monotonic()
        wall = (end - start) if start is not None else 0.0
        sim = self.core.time_s
        summary: dict[str, object] = {
            "mode": "lockstep" if self.lockstep else "realtime",
            "sim_time_s": sim,
            "wall_s": wall,
            "peak_resident_kb": peak_resident_kb(),
            "first_step_process_age_s": getattr(self, "first_step_process_age_s", None),
            "rejoin_waits_s": [round(w, 3) for w in self.rejoin_waits_s],
            "real_time_factor": sim / wall if wall > 0 else None,
            **self.counters,
            "camera_destination_changes": self.camera_to.changes,
            "camera_resolve_failures": self.camera_to.failures,
        }
        if self._pinned:
            summary["companion_address_changes"] = self.companion_to.changes
            summary["companion_address_resolve_failures"] = self.companion_to.failures
        if self.tcp is not None and self.tcp.endpoints:
            summary["tcp"] = self.tcp.stats()
        pacer = getattr(self, "pacer", None)
        if pacer is not None and not self.lockstep:
            summary["late_steps"] = pacer.late_steps
            summary["max_lag_s"] = pacer.max_lag_s
        return summary

    def _report_progress(self, now: float) -> None:
        assert self.progress is not None
        wall = now - self.wall_start_s
        sim = self.core.time_s
        rtf = sim / wall if wall > 0 else 0.0
        print(f"progress t={sim:.2f} rtf={rtf:.1f}", file=self.progress, flush=True)
