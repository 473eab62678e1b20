"""Each vehicle's companion link served on TCP too, as ArduPilot SITL serves SERIAL0.

A vehicle with ``tcp`` set gets a listener there (ArduPilot SITL: 5760 + 10 *
instance). What a client sends is cut into whole frames
(``mavlink_dialect.stream``) and each read's frames go to
``PlantCore.receive_link`` exactly as a UDP datagram on that vehicle's link
would; every datagram the core sends on that link goes to the UDP peer (the
runner's business) and, written whole, to every connected client.

ArduPilot's SERIAL0 serves one client at a time; this listener takes
several (a companion and a ground-station tool, say), all of them talking
to the same vehicle as if each were its link. Which of them is the
companion's connection -- the one muted when the companion dies -- is told
by the frames' headers, as ``PlantCore`` tells its companion by the decoded
messages: one that carries a frame of the vehicle's own system id from a
component that is neither the autopilot nor the camera
(``NOT_COMPANION_COMPONENTS``). A ground-station tool (its own system id)
or ``formation camera`` (the camera component) never is.

A vehicle with a configured ``companion_address`` takes clients from that address's
host only (``admits_host``; a client's port is ephemeral, so not the port): another
is closed at once and counted (``clients_refused_other_host``).

A client that disconnects, errs or does not read (its send buffer full: a
frame cannot be half written) is dropped and counted; nothing here ever
blocks the plant. Bytes that are no frame are counted by the splitter and
dropped.

Runner code: it touches sockets, but no clock.
"""

from __future__ import annotations

import select
import socket
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from mavlink_dialect.framing import (
    CHECKSUM_LEN,
    HEADER_LEN,
    IFLAG_SIGNED,
    MAVLINK1_MARKER,
    MAVLINK2_MARKER,
    SIGNATURE_LEN,
)
from mavlink_dialect.stream import HEADER_LEN_V1, FrameSplitter
from sitl_plant.config import VehicleConfig
from sitl_plant.core import NOT_COMPANION_COMPONENTS

READ_BYTES = 65536
READS_PER_WAKE = 16
"""A client that floods its socket is read this many times per wake-up, then the others."""
LISTEN_BACKLOG = 8
SEND_BUFFER_BYTES = 1 << 20
"""Kernel send buffer per client: many seconds of telemetry for one that reads slowly."""


class TcpLinkError(Exception):
    """A listener cannot be opened (one line)."""


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    index: int
    splitter: FrameSplitter = field(default_factory=FrameSplitter)
    muted: bool = False
    """The connection of a companion that has died: what it still sends is dropped."""


@dataclass
class _Endpoint:
    """One vehicle's listener, its clients and its counters."""

    index: int
    sysid: int
    port: int
    listener: socket.socket
    clients: list[_Client] = field(default_factory=list)
    counters: Counter[str] = field(default_factory=Counter)
    companion: _Client | None = None
    """The client the vehicle's companion spoke on last (``_from_companion``)."""


COUNTERS = (
    "clients_accepted",
    "clients_disconnected",
    "clients_dropped_not_reading",
    "clients_dropped_on_error",
    "bytes_from_dead_companions",
    *(f"stream_{name}" for name in FrameSplitter().counters()),
)
"""Reported for every endpoint, zeros included (``accept_errors`` and
``clients_refused_other_host`` only when there are any)."""

ReceiveLink = Callable[[int, bytes], int]
"""``PlantCore.receive_link``: vehicle index and datagram in, valid messages out."""
AdmitsHost = Callable[[int, str], bool]
"""Vehicle index and a connecting client's IP address in: may it speak on that link?"""


class TcpLinks:
    """The TCP listeners and clients of every vehicle that serves one."""

    def __init__(
        self, vehicles: Sequence[VehicleConfig], admits_host: AdmitsHost | None = None
    ) -> None:
        self._admits_host = admits_host
        self.endpoints: dict[int, _Endpoint] = {}
        """By vehicle index."""
        self._listeners: dict[int, _Endpoint] = {}
        self._clients: dict[int, _Client] = {}
        """Both by file descriptor."""
        self._poller: select.poll | None = None
        try:
            for index, vehicle in enumerate(vehicles):
                if vehicle.tcp is not None:
                    listener = _listen(vehicle.tcp.host, vehicle.tcp.port)
                    endpoint = _Endpoint(index, vehicle.sysid, vehicle.tcp.port, listener)
                    self.endpoints[index] = endpoint
                    self._listeners[listener.fileno()] = endpoint
        except TcpLinkError:
            self.close()
            raise

    def attach(self, poller: select.poll) -> None:
        """Register the listeners (and, from now on, every client) with ``poller``."""
        self._poller = poller
        for fd in self._listeners:
            poller.register(fd, select.POLLIN)

    def handles(self, fd: int) -> bool:
        return fd in self._listeners or fd in self._clients

    def on_ready(self, fd: int, receive: ReceiveLink) -> None:
        """The descriptor ``fd`` (one of ours) is ready: accept, or read and deliver."""
        endpoint = self._listeners.get(fd)
        if endpoint is not None:
            self._accept(endpoint)
            return
        client = self._clients.get(fd)
        if client is not None:
            self._read(client, receive)

    def send(self, index: int, data: bytes) -> None:
        """One datagram the core sent on vehicle ``index``'s link, to all its clients."""
        endpoint = self.endpoints.get(index)
        if endpoint is None or not endpoint.clients:
            return
        for client in list(endpoint.clients):
            try:
                sent = client.sock.send(data)
            except BlockingIOError:
                sent = 0
            except OSError:
                self._drop(client, "clients_dropped_on_error")
                continue
            if sent < len(data):
                self._drop(client, "clients_dropped_not_reading")

    def companion_died(self, index: int) -> None:
        """Mute the connection the vehicle's companion spoke on (it may talk until its
        SIGKILL lands; a restarted one connects anew). Other clients, a ground-station
        tool's, talk and hear on."""
        endpoint = self.endpoints.get(index)
        if endpoint is not None and endpoint.companion is not None:
            endpoint.companion.muted = True
            endpoint.companion = None

    # -- clients ------------------------------------------------------------------

    def _accept(self, endpoint: _Endpoint) -> None:
        while True:
            try:
                sock, peer = endpoint.listener.accept()
            except BlockingIOError:
                return
            except OSError:  # out of descriptors, or the client gave up already
                endpoint.counters["accept_errors"] += 1
                return
            if self._admits_host is not None and not self._admits_host(endpoint.index, peer[0]):
                endpoint.counters["clients_refused_other_host"] += 1
                sock.close()
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            client = _Client(sock, endpoint.index)
            endpoint.clients.append(client)
            endpoint.counters["clients_accepted"] += 1
            self._clients[sock.fileno()] = client
            if self._poller is not None:
                self._poller.register(sock, select.POLLIN)

    def _read(self, client: _Client, receive: ReceiveLink) -> None:
        endpoint = self.endpoints[client.index]
        for _ in range(READS_PER_WAKE):
            try:
                data = client.sock.recv(READ_BYTES)
            except BlockingIOError:
                return
            except ConnectionResetError:  # it left with our telemetry unread
                self._drop(client, "clients_disconnected")
                return
            except OSError:
                self._drop(client, "clients_dropped_on_error")
                return
            if not data:
                self._drop(client, "clients_disconnected")
                return
            chunk = client.splitter.feed(data)
            if not chunk:
                continue
            if client.muted:
                endpoint.counters["bytes_from_dead_companions"] += len(chunk)
            elif receive(client.index, chunk) and _from_companion(chunk, endpoint.sysid):
                endpoint.companion = client

    def _drop(self, client: _Client, reason: str) -> None:
        endpoint = self.endpoints[client.index]
        endpoint.counters[reason] += 1
        self._retire_splitter(endpoint, client.splitter)
        fd = client.sock.fileno()
        if self._poller is not None:
            self._poller.unregister(fd)
        del self._clients[fd]
        endpoint.clients.remove(client)
        if endpoint.companion is client:
            endpoint.companion = None
        client.sock.close()

    @staticmethod
    def _retire_splitter(endpoint: _Endpoint, splitter: FrameSplitter) -> None:
        """A gone client's stream counts stay in its vehicle's totals."""
        splitter.discard_pending()
        for name, value in splitter.counters().items():
            endpoint.counters[f"stream_{name}"] += value

    # -- reporting and shutdown ---------------------------------------------------

    def stats(self) -> dict[str, dict[str, object]]:
        """Per vehicle (by system id): its port and counters, live clients' streams included."""
        out: dict[str, dict[str, object]] = {}
        for endpoint in self.endpoints.values():
            totals = Counter(dict.fromkeys(COUNTERS, 0))
            totals.update(endpoint.counters)
            for client in endpoint.clients:
                for name, value in client.splitter.counters().items():
                    totals[f"stream_{name}"] += value
            out[str(endpoint.sysid)] = {
                "port": endpoint.port,
                "clients_connected": len(endpoint.clients),
                **dict(sorted(totals.items())),
            }
        return out

    def close(self) -> None:
        for endpoint in self.endpoints.values():
            for client in endpoint.clients:
                client.sock.close()
            endpoint.clients.clear()
            endpoint.listener.close()
        self._clients.clear()


def _from_companion(frames: bytes, sysid: int) -> bool:
    """Whether any of ``frames`` (whole MAVLink 1 or 2 frames back to back, as
    ``FrameSplitter.feed`` gives them) comes from vehicle ``sysid``'s companion: that
    system id, a component other than the autopilot and the camera. MAVLink 2 has the
    system and component ids at bytes 5 and 6, MAVLink 1 at bytes 3 and 4."""
    start, size = 0, len(frames)
    while start < size:
        if frames[start] == MAVLINK2_MARKER and size - start >= HEADER_LEN:
            ids = frames[start + 5], frames[start + 6]
            end = start + HEADER_LEN + frames[start + 1] + CHECKSUM_LEN
            if frames[start + 2] & IFLAG_SIGNED:
                end += SIGNATURE_LEN
        elif frames[start] == MAVLINK1_MARKER and size - start >= HEADER_LEN_V1:
            ids = frames[start + 3], frames[start + 4]
            end = start + HEADER_LEN_V1 + frames[start + 1] + CHECKSUM_LEN
        else:
            return False  # no frame: the splitter gives none of these
        if ids[0] == sysid and ids[1] not in NOT_COMPANION_COMPONENTS:
            return True
        start = end
    return False


def _listen(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # past TIME_WAIT, as ArduPilot
    sock.setblocking(False)
    try:
        sock.bind((host, port))
        sock.listen(LISTEN_BACKLOG)
    except OSError as exc:
        sock.close()
        raise TcpLinkError(f"cannot listen on tcp {host}:{port}: {exc.strerror}") from exc
    return sock
