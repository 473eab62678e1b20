"""The companion's MAVLink link to its autopilot, named by a URL as pymavlink names it.

* ``udpout:HOST:PORT`` -- send there from an ephemeral port and take the
  replies (the plant answers the address it was sent from); the default,
  to ``network.autopilot``.
* ``udp:HOST:PORT`` -- bind there and answer whoever sent last (pymavlink's
  and MAVProxy's ``udp:``, also spelt ``udpin:``): for an autopilot that
  sends first, as PX4 SITL's offboard link does to 14540 + instance.
  Nothing goes out before a datagram has come in (counted).
* ``tcp:HOST:PORT`` -- connect there (ArduPilot SITL serves SERIAL0 on
  5760 + 10 * instance); when the connection is refused or drops, connect
  again with back-off (``RECONNECT_FIRST_S`` doubling up to
  ``RECONNECT_MAX_S``), each attempt counted, each outage logged in one
  line. The byte
  stream is cut into whole frames (``mavlink_dialect.stream``) and each
  read's frames go to the core as one datagram, so the core cannot tell TCP
  from UDP: in lockstep a step's telemetry, which the plant writes at once,
  normally arrives in one read. (Two steps' telemetry in one read happens
  only once the plant has stopped waiting for the first of them; the core
  then answers the later step alone, as the earlier one is missed anyway.)

This is runner code: it alone of the companion touches the link's socket.
Times are the runner's monotonic clock, given as ``now_s``.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from companion.config import CompanionNetwork
from mavlink_dialect.stream import FrameSplitter

MAX_DATAGRAM = 65535
RECONNECT_FIRST_S = 0.1
RECONNECT_MAX_S = 2.0
TCP_READ_BYTES = 65536

Scheme = Literal["udpout", "udp", "tcp"]
SCHEMES: dict[str, Scheme] = {"udpout": "udpout", "udp": "udp", "udpin": "udp", "tcp": "tcp"}
URL_FORMS = "udpout:HOST:PORT, udp:HOST:PORT or tcp:HOST:PORT"


class LinkUrlError(ValueError):
    """A link URL that names no link (one line)."""


class LinkOpenError(Exception):
    """The link cannot be opened: its host does not resolve, its port cannot be bound."""


@dataclass(frozen=True)
class LinkUrl:
    scheme: Scheme
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_link_url(text: str) -> LinkUrl:
    """``udpout:``/``udp:``/``udpin:``/``tcp:HOST:PORT``; ``LinkUrlError`` otherwise."""
    name, sep, rest = text.partition(":")
    scheme = SCHEMES.get(name)
    if not sep or scheme is None:
        raise LinkUrlError(f"expected {URL_FORMS}, got {text!r}")
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise LinkUrlError(f"{text!r} has no HOST:PORT (expected {URL_FORMS})")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise LinkUrlError(f"port {port!r} of {text!r} is not a number within 1..65535")
    return LinkUrl(scheme, host, int(port))


def link_url(network: CompanionNetwork) -> LinkUrl:
    """The link a companion's network settings name: ``link``, else udpout to ``autopilot``."""
    if network.link is not None:
        return parse_link_url(network.link)
    return LinkUrl("udpout", network.autopilot.host, network.autopilot.port)


def _resolve(url: LinkUrl) -> tuple[str, int]:
    try:
        return socket.gethostbyname(url.host), url.port
    except OSError as exc:
        raise LinkOpenError(f"cannot resolve host {url.host!r}: {exc}") from exc


def local_bind_host(url: LinkUrl, resolved_host: str) -> str | None:
    """The address a link's socket binds, where other senders may reach it: ``udpout``
    binds loopback for an autopilot on loopback and every interface otherwise (its
    datagrams must reach the autopilot), ``udp`` its URL's (resolved) host; ``tcp`` only
    connects and binds nothing that takes a stranger's bytes (None)."""
    if url.scheme == "udpout":
        return "127.0.0.1" if resolved_host.startswith("127.") else "0.0.0.0"
    if url.scheme == "udp":
        return resolved_host
    return None


def _sendto(sock: socket.socket, data: bytes, to: tuple[str, int]) -> bool:
    try:
        sock.sendto(data, to)
    except OSError:
        return False
    return True


def _writable(sock: socket.socket) -> bool:
    poller = select.poll()
    poller.register(sock, select.POLLOUT)
    return bool(poller.poll(0))


def _log_stderr(line: str) -> None:
    print(f"companion: {line}", file=sys.stderr, flush=True)


class LinkTransport:
    """What the runner's loop needs of a link: a descriptor to poll, datagrams in
    and out, and timers of its own (TCP's reconnection)."""

    url: LinkUrl
    bound_host: str | None = None
    """What its socket binds that others may send to (``local_bind_host``)."""

    def __init__(self) -> None:
        self.counters: Counter[str] = Counter()

    def poll_registration(self) -> tuple[int, int] | None:
        """The descriptor to poll and its events; None while there is none."""
        raise NotImplementedError

    def receive(self, now_s: float) -> bytes | None:
        """The next datagram (or chunk of whole frames); None when nothing more waits."""
        raise NotImplementedError

    def send(self, data: bytes, now_s: float) -> bool:
        """Send one datagram; False on a socket error (what is not sent for want of a
        peer or a connection is counted here instead)."""
        raise NotImplementedError

    def next_timer_s(self) -> float | None:
        return None

    def handle_timer(self, now_s: float) -> None:
        return None

    def stats(self) -> dict[str, object]:
        return {"url": str(self.url), **dict(sorted(self.counters.items()))}

    def close(self) -> None:
        raise NotImplementedError


class UdpOutLink(LinkTransport):
    """``udpout:``: to the autopilot from an ephemeral port; replies from anyone."""

    def __init__(self, url: LinkUrl) -> None:
        super().__init__()
        self.url = url
        self.to = _resolve(url)
        self.bound_host = local_bind_host(url, self.to[0])
        assert self.bound_host is not None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        # Loopback for an autopilot on this machine: nothing else may reach the socket.
        self.sock.bind((self.bound_host, 0))
        self._registration = (self.sock.fileno(), select.POLLIN)

    def poll_registration(self) -> tuple[int, int] | None:
        return self._registration

    def receive(self, now_s: float) -> bytes | None:
        try:
            return self.sock.recv(MAX_DATAGRAM)
        except BlockingIOError:
            return None

    def send(self, data: bytes, now_s: float) -> bool:
        return _sendto(self.sock, data, self.to)

    def close(self) -> None:
        self.sock.close()


class UdpListenLink(LinkTransport):
    """``udp:``: bound to the URL's address; answers the last sender."""

    def __init__(self, url: LinkUrl) -> None:
        super().__init__()
        self.url = url
        address = _resolve(url)
        self.bound_host = local_bind_host(url, address[0])
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.bind(address)
        except OSError as exc:
            self.sock.close()
            raise LinkOpenError(f"cannot bind udp {url.host}:{url.port}: {exc.strerror}") from exc
        self.peer: tuple[str, int] | None = None
        self._registration = (self.sock.fileno(), select.POLLIN)

    def poll_registration(self) -> tuple[int, int] | None:
        return self._registration

    def receive(self, now_s: float) -> bytes | None:
        try:
            data, peer = self.sock.recvfrom(MAX_DATAGRAM)
        except BlockingIOError:
            return None
        if peer != self.peer:
            self.counters["peer_changes"] += 1
            self.peer = peer
        return data

    def send(self, data: bytes, now_s: float) -> bool:
        if self.peer is None:
            self.counters["unsent_no_peer"] += 1
            return True
        return _sendto(self.sock, data, self.peer)

    def close(self) -> None:
        self.sock.close()


class TcpLink(LinkTransport):
    """``tcp:``: a client connection, reconnected with back-off; frames reassembled."""

    def __init__(self, url: LinkUrl, now_s: float, log: Callable[[str], None]) -> None:
        super().__init__()
        self.url = url
        self.to = _resolve(url)
        self.log = log
        self.splitter = FrameSplitter()
        self.sock: socket.socket | None = None
        self.connected = False
        self._retry_at_s: float | None = None
        self._backoff_s = RECONNECT_FIRST_S
        self._quiet = False
        """A failure is logged once until the next connection (not at every retry)."""
        self._connect(now_s)

    # -- connection ---------------------------------------------------------------

    def _connect(self, now_s: float) -> None:
        self._retry_at_s = None
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        # A step's setpoint is one small write the autopilot waits for in lockstep.
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock
        code = sock.connect_ex(self.to)
        if code == 0:
            self._connected()
        elif code not in (errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY):
            self._failed(now_s, "connect failed", code)

    def _connected(self) -> None:
        self.connected = True
        self.counters["connects"] += 1
        if self._quiet:
            self.log(f"link {self.url} connected again")
        self._quiet = False

    def _failed(self, now_s: float, what: str, code: int | None) -> None:
        """Close the socket and try again after the back-off."""
        was_connected = self.connected
        if self.sock is not None:
            self.sock.close()
        self.sock = None
        self.connected = False
        if self.splitter.discard_pending():
            self.counters["frames_cut_by_disconnects"] += 1
        self.counters["disconnects" if was_connected else "connect_failures"] += 1
        if not self._quiet:
            reason = f" ({os.strerror(code)})" if code else ""
            self.log(f"link {self.url}: {what}{reason}; reconnecting with back-off")
            self._quiet = True
        self._retry_at_s = now_s + self._backoff_s
        self._backoff_s = min(2 * self._backoff_s, RECONNECT_MAX_S)

    def next_timer_s(self) -> float | None:
        return self._retry_at_s

    def handle_timer(self, now_s: float) -> None:
        if self._retry_at_s is not None and now_s >= self._retry_at_s:
            self._connect(now_s)

    def poll_registration(self) -> tuple[int, int] | None:
        if self.sock is None:
            return None
        return self.sock.fileno(), select.POLLIN if self.connected else select.POLLOUT

    # -- data ---------------------------------------------------------------------

    def receive(self, now_s: float) -> bytes | None:
        sock = self.sock
        if sock is None:
            return None
        if not self.connected:  # poll says the connection attempt has ended
            self._settle(sock, now_s)
            return None
        while True:
            try:
                data = sock.recv(TCP_READ_BYTES)
            except BlockingIOError:
                return None
            except OSError as exc:
                self._failed(now_s, "connection lost", exc.errno)
                return None
            if not data:
                self._failed(now_s, "connection closed by the autopilot", None)
                return None
            chunk = self.splitter.feed(data)
            if chunk:
                # Back-off starts afresh only with an autopilot that speaks MAVLink, not
                # with one that accepts connections and drops them.
                self._backoff_s = RECONNECT_FIRST_S
                return chunk

    def _settle(self, sock: socket.socket, now_s: float) -> None:
        """The connection attempt has ended: connected, or failed."""
        code = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if code:
            self._failed(now_s, "connect failed", code)
        else:
            self._connected()

    def send(self, data: bytes, now_s: float) -> bool:
        sock = self.sock
        if sock is not None and not self.connected and _writable(sock):
            self._settle(sock, now_s)  # the first heartbeat need not wait for the poll
            sock = self.sock
        if sock is None or not self.connected:
            self.counters["unsent_disconnected"] += 1
            return True
        try:
            sent = sock.send(data)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            self._failed(now_s, "connection lost", exc.errno)
            return False
        if sent == 0:
            self.counters["unsent_buffer_full"] += 1  # the autopilot does not read
        elif sent < len(data):
            # The stream now ends inside a frame: only a new connection is clean again.
            self._failed(now_s, "send buffer full mid-frame", None)
        return True

    def stats(self) -> dict[str, object]:
        return {
            **super().stats(),
            **{f"stream_{k}": v for k, v in self.splitter.counters().items()},
        }

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None


def open_link(
    url: LinkUrl, now_s: float, log: Callable[[str], None] = _log_stderr
) -> LinkTransport:
    """The transport of ``url``, open (TCP: its first connection attempt under way)."""
    if url.scheme == "udpout":
        return UdpOutLink(url)
    if url.scheme == "udp":
        return UdpListenLink(url)
    return TcpLink(url, now_s, log)
