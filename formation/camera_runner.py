"""The process of ``formation camera``: vehicle links and camera sockets around ``CameraBridge``.

The only part that touches sockets, signals and the clock (``time.monotonic``,
the bridge's ``now_s``). Each distinct vehicle URL is opened once -- the
bridge tells the vehicles on it apart by system id:

* ``udp:HOST:PORT`` binds there and listens (where a plant's ``--gcs
  udpout:`` or MAVProxy's ``--out`` sends); what the camera says goes to
  every address heard from on it (the latest ``MAX_UDP_PEERS``; nothing
  before one is);
* ``udpout:HOST:PORT`` sends there from an ephemeral port and hears the
  answers;
* ``tcp:HOST:PORT`` connects (as to ArduPilot SITL's 5760 + 10 * instance)
  and connects again a second after a refusal or a close; the byte stream
  is cut into whole frames (``mavlink_dialect.stream``) before the bridge
  decodes them.

Camera packets go from one unbound UDP socket to each companion's camera
address. SIGINT and SIGTERM stop it; ``--stats FILE`` gets the bridge's
counters, the runner's (camera datagrams sent, send errors by errno) and
each link's (bytes received, sends without a peer, errors by errno, TCP
connections and what its stream splitter discarded) as JSON, once a second
and at the end.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import selectors
import signal
import socket
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Literal

from formation.camera_bridge import CameraBridge, ToCompanion, ToVehicle
from mavlink_dialect.stream import FrameSplitter

POLL_S = 0.05
"""Longest wait for input: the shared time base's staleness runs on this clock."""
TCP_RETRY_S = 1.0
STATS_PERIOD_S = 1.0
MAX_TCP_PENDING = 65536
"""Bytes waiting for a slow TCP peer at most; more is dropped (counted)."""
MAX_UDP_PEERS = 8
"""A listening link answers the latest this many addresses it heard from."""
READS_PER_WAKE = 64
"""Datagrams read from one link before the others get their turn."""


def _errno_name(code: int | None) -> str:
    return errno.errorcode.get(code or 0, str(code))


class LinkUrlError(ValueError):
    pass


@dataclass(frozen=True, slots=True)
class LinkUrl:
    kind: Literal["udp", "udpout", "tcp"]
    host: str
    port: int

    @property
    def text(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_link_url(text: str) -> LinkUrl:
    """``udp:HOST:PORT``, ``udpout:HOST:PORT`` or ``tcp:HOST:PORT``."""
    kind, _, rest = text.partition(":")
    host, _, port = rest.rpartition(":")
    if kind not in ("udp", "udpout", "tcp") or not host or not port.isdigit():
        raise LinkUrlError(
            f"expected udp:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT, got {text!r}"
        )
    if not 0 < int(port) < 65536:
        raise LinkUrlError(f"port {port} of {text!r} is not in 1..65535")
    return LinkUrl(kind, host, int(port))  # type: ignore[arg-type]


class _Link:
    """One vehicle URL's socket."""

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self.counters: Counter[str] = Counter()
        self.sock: socket.socket | None = None
        self.peers: list[tuple[str, int]] = []
        self.splitter = FrameSplitter()
        self.stream_totals: Counter[str] = Counter()
        """The splitter counters of the connections before this one."""
        self.pending = b""
        self.connecting = False
        self.retry_at_s = 0.0
        self.destination = (url.host, url.port)

    def open(self) -> None:
        if self.url.kind == "tcp":
            return  # connected by ``tick``
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        if self.url.kind == "udp":
            try:
                sock.bind(self.destination)
            except OSError:
                sock.close()
                raise
        else:
            self.peers = [self.destination]
        self.sock = sock

    def stats(self) -> dict[str, object]:
        """Its counters; a TCP link's with what its streams' splitters handed out and
        discarded, over all its connections."""
        out: dict[str, object] = dict(sorted(self.counters.items()))
        if self.url.kind == "tcp":
            totals = Counter(self.stream_totals)
            totals.update(self.splitter.counters())
            out["stream"] = dict(totals)
        return out

    def tick(self, now_s: float, selector: selectors.BaseSelector) -> None:
        """TCP: connect when due; finish a connection in progress."""
        if self.url.kind != "tcp":
            return
        if self.sock is None and now_s >= self.retry_at_s:
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                code = sock.connect_ex(self.destination)
            except OSError as exc:  # a host name that does not resolve
                code = exc.errno or errno.EHOSTUNREACH
            if code not in (0, errno.EINPROGRESS):
                sock.close()
                self._tcp_failed(now_s, code)
                return
            self.sock, self.connecting = sock, code != 0
            selector.register(sock, selectors.EVENT_READ | selectors.EVENT_WRITE, self)
            if code == 0:
                self._tcp_connected(selector)

    def writable(self, now_s: float, selector: selectors.BaseSelector) -> None:
        assert self.sock is not None
        if self.connecting:
            code = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if code:
                self._close(now_s, selector)
                self._tcp_failed(now_s, code)
                return
            self._tcp_connected(selector)
        self._flush(now_s, selector)

    def _tcp_connected(self, selector: selectors.BaseSelector) -> None:
        assert self.sock is not None
        self.connecting = False
        self.counters["tcp_connects"] += 1
        selector.modify(self.sock, selectors.EVENT_READ, self)

    def _tcp_failed(self, now_s: float, code: int) -> None:
        self.counters[f"tcp_connect_failures_{_errno_name(code)}"] += 1
        self.retry_at_s = now_s + TCP_RETRY_S

    def _close(self, now_s: float, selector: selectors.BaseSelector) -> None:
        if self.sock is not None:
            with contextlib.suppress(KeyError, ValueError):
                selector.unregister(self.sock)
            self.sock.close()
        self.sock, self.pending, self.connecting = None, b"", False
        self.stream_totals.update(self.splitter.counters())
        self.splitter = FrameSplitter()  # a frame cut by the close is no frame
        self.retry_at_s = now_s + TCP_RETRY_S

    def read(self, now_s: float, selector: selectors.BaseSelector) -> list[bytes]:
        """What arrived: datagrams, or the stream's whole frames."""
        assert self.sock is not None
        if self.url.kind == "tcp":
            if self.connecting:
                return []
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return []
            except OSError as exc:
                data = b""
                self.counters[f"tcp_errors_{_errno_name(exc.errno)}"] += 1
            if not data:
                self.counters["tcp_closed"] += 1
                self._close(now_s, selector)
                return []
            frames = self.splitter.feed(data)
            return [frames] if frames else []
        out: list[bytes] = []
        while len(out) < READS_PER_WAKE:
            try:
                data, address = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError as exc:  # e.g. ECONNREFUSED from an earlier udpout send
                self.counters[f"receive_errors_{_errno_name(exc.errno)}"] += 1
                return out
            if self.url.kind == "udp" and address not in self.peers:
                self.peers = [*self.peers[1 - MAX_UDP_PEERS :], address]
            out.append(data)
        return out

    def send(self, data: bytes, now_s: float, selector: selectors.BaseSelector) -> None:
        if self.sock is None or self.connecting or (self.url.kind == "udp" and not self.peers):
            self.counters["unsent_no_peer"] += 1
            return
        if self.url.kind == "tcp":
            if len(self.pending) + len(data) > MAX_TCP_PENDING:
                self.counters["unsent_tcp_full"] += 1
                return
            self.pending += data
            self._flush(now_s, selector)
            return
        for peer in self.peers:
            try:
                self.sock.sendto(data, peer)
            except OSError as exc:
                self.counters[f"send_errors_{_errno_name(exc.errno)}"] += 1

    def _flush(self, now_s: float, selector: selectors.BaseSelector) -> None:
        if self.sock is None or not self.pending:
            return
        try:
            sent = self.sock.send(self.pending)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            self.counters[f"send_errors_{_errno_name(exc.errno)}"] += 1
            self._close(now_s, selector)
            return
        self.pending = self.pending[sent:]
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if self.pending else 0)
        selector.modify(self.sock, events, self)


class CameraStartError(Exception):
    """A socket could not be opened (the message says which)."""


class CameraRunner:
    def __init__(self, bridge: CameraBridge, links: list[LinkUrl], stats: Path | None) -> None:
        self.bridge = bridge
        self.stats_path = stats
        self.counters: Counter[str] = Counter()
        self.links = {url.text: _Link(url) for url in links}
        self.stop = False
        self.opened = False

    def _stop(self, _signum: int, _frame: FrameType | None) -> None:
        self.stop = True

    def run(self) -> int:
        selector = selectors.DefaultSelector()
        camera = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._open(selector)
            signal.signal(signal.SIGINT, self._stop)
            signal.signal(signal.SIGTERM, self._stop)
            self._loop(selector, camera)
        finally:
            if self.opened:
                self._write_stats()
            camera.close()
            for link in self.links.values():
                if link.sock is not None:
                    link.sock.close()
            selector.close()
        return 0

    def _open(self, selector: selectors.BaseSelector) -> None:
        for link in self.links.values():
            try:
                link.open()
            except OSError as exc:
                raise CameraStartError(f"{link.url.text}: {exc.strerror or exc}") from None
            if link.sock is not None:
                selector.register(link.sock, selectors.EVENT_READ, link)
        self.opened = True

    def _loop(self, selector: selectors.BaseSelector, camera: socket.socket) -> None:
        next_stats_s = 0.0
        while not self.stop:
            now = time.monotonic()
            for link in self.links.values():
                link.tick(now, selector)
            wait = min(POLL_S, max(0.0, self.bridge.next_timer() - now))
            for key, events in selector.select(wait):
                link = key.data
                now = time.monotonic()
                if events & selectors.EVENT_WRITE:
                    link.writable(now, selector)
                if events & selectors.EVENT_READ and link.sock is not None:
                    for data in link.read(now, selector):
                        link.counters["received_bytes"] += len(data)
                        self.bridge.receive(link.url.text, data, now)
                self._send(camera, selector, now)
            now = time.monotonic()
            self.bridge.handle_timer(now)
            self._send(camera, selector, now)
            if self.stats_path is not None and now >= next_stats_s:
                next_stats_s = now + STATS_PERIOD_S
                self._write_stats()

    def _send(self, camera: socket.socket, selector: selectors.BaseSelector, now: float) -> None:
        for out in self.bridge.take_outgoing():
            if isinstance(out, ToVehicle):
                self.links[out.link].send(out.data, now, selector)
                continue
            assert isinstance(out, ToCompanion)
            try:
                camera.sendto(out.data, (out.host, out.port))
                self.counters["camera_datagrams_sent"] += 1
            except OSError as exc:
                self.counters[f"camera_send_errors_{_errno_name(exc.errno)}"] += 1

    def _write_stats(self) -> None:
        if self.stats_path is None:
            return
        stats = {**self.bridge.stats(), "runner": dict(sorted(self.counters.items()))}
        stats["links"] = {text: link.stats() for text, link in self.links.items()}
        tmp = self.stats_path.with_name(self.stats_path.name + ".tmp")
        try:
            tmp.write_text(json.dumps(stats, indent=2) + "\n")
            os.replace(tmp, self.stats_path)
        except OSError as exc:
            if not self.counters["stats_write_errors"]:
                print(f"formation camera: --stats {self.stats_path}: {exc}", file=sys.stderr)
            self.counters["stats_write_errors"] += 1
