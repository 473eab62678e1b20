"""The process of ``formation camera``: vehicle links and camera sockets around ``CameraBridge``.

The only part that touches sockets, signals and the clock (``time.monotonic``,
the bridge's ``now_s``). Each distinct vehicle URL is opened once -- the
bridge tells the vehicles on it apart by system id. URLs and transports are
the companion's (``companion.link_transport``), with one difference:

* ``udp:HOST:PORT`` (also spelt ``udpin:``) binds there and listens (where a
  plant's ``--gcs udpout:`` or MAVProxy's ``--out`` sends). Unlike the
  companion's, which answers only the last sender, the camera's answers every
  address heard from on it (the latest ``MAX_UDP_PEERS``; nothing before one
  is): a ground-station port may be fed by several senders, each carrying
  vehicles the camera asks for streams (``_UdpListenPeers``);
* ``udpout:HOST:PORT`` sends there from an ephemeral port and hears the
  answers;
* ``tcp:HOST:PORT`` connects (as to ArduPilot SITL's 5760 + 10 * instance)
  and, after a refusal or a close, connects again with the companion's
  back-off (``RECONNECT_FIRST_S`` doubling up to ``RECONNECT_MAX_S``, each
  attempt counted, each outage logged in one line); the byte stream is cut
  into whole frames (``mavlink_dialect.stream``) before the bridge decodes
  them. A frame that cannot be written whole now is not queued: the kernel's
  buffer full, it is dropped (counted); cut mid-frame, the stream is
  reconnected.

What the camera says when is the bridge's business: on ``udp:`` and ``tcp:``
links it stays silent until the vehicle speaks; on ``udpout:`` it speaks
first. Host names are resolved once, at start (one that does not resolve is a
start error, as for the companion).

Camera packets go from one unbound UDP socket to each companion's camera
address. SIGINT and SIGTERM stop it; ``--stats FILE`` gets the bridge's
counters, the runner's (camera datagrams sent, send errors by errno) and
each link's (``LinkTransport.stats``: its URL, bytes received, sends without
a peer or a connection, send and receive errors, TCP connects, disconnects,
connect failures and the stream splitter's counts) as JSON, once a second
and at the end.
"""

from __future__ import annotations

import errno
import json
import os
import select
import signal
import socket
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

from companion import link_transport
from companion.link_transport import (
    MAX_DATAGRAM,
    LinkOpenError,
    LinkTransport,
    LinkUrlError,
    Scheme,
    UdpListenLink,
    open_link,
)
from formation.camera_bridge import CameraBridge, ToCompanion, ToVehicle

__all__ = [
    "MAX_UDP_PEERS",
    "CameraRunner",
    "CameraStartError",
    "LinkUrl",
    "LinkUrlError",
    "parse_link_url",
]

POLL_S = 0.05
"""Longest wait for input: the shared time base's staleness runs on this clock."""
STATS_PERIOD_S = 1.0
MAX_UDP_PEERS = 8
"""A listening link answers the latest this many addresses it heard from."""
READS_PER_WAKE = 64
"""Datagrams (or chunks of frames) read from one link before the others get their turn."""


def _errno_name(code: int | None) -> str:
    return errno.errorcode.get(code or 0, str(code))


@dataclass(frozen=True)
class LinkUrl(link_transport.LinkUrl):
    """``companion.link_transport``'s URL, with the names ``formation camera``'s command
    line reads it by (``udpin:`` is ``udp:`` here too)."""

    @property
    def kind(self) -> Scheme:
        return self.scheme

    @property
    def text(self) -> str:
        """The normalised URL: the bridge's name of the link."""
        return str(self)


def parse_link_url(text: str) -> LinkUrl:
    """``companion.link_transport.parse_link_url``: ``udp:``/``udpin:``/``udpout:``/
    ``tcp:HOST:PORT``; ``LinkUrlError`` (one line) otherwise."""
    url = link_transport.parse_link_url(text)
    return LinkUrl(url.scheme, url.host, url.port)


class _UdpListenPeers(UdpListenLink):
    """``udp:`` bound as the companion's, answering each of the latest ``MAX_UDP_PEERS``
    addresses heard from instead of the last one only."""

    def __init__(self, url: link_transport.LinkUrl) -> None:
        super().__init__(url)
        self.peers: list[tuple[str, int]] = []

    def receive(self, now_s: float) -> bytes | None:
        try:
            data, peer = self.sock.recvfrom(MAX_DATAGRAM)
        except BlockingIOError:
            return None
        if peer not in self.peers:
            self.counters["peers_heard"] += 1
            self.peers = [*self.peers[1 - MAX_UDP_PEERS :], peer]
        self.peer = peer
        return data

    def send(self, data: bytes, now_s: float) -> bool:
        if not self.peers:
            self.counters["unsent_no_peer"] += 1
            return True
        sent = True
        for peer in self.peers:
            try:
                self.sock.sendto(data, peer)
            except OSError:
                sent = False
        return sent


def _log_stderr(line: str) -> None:
    print(f"formation camera: {line}", file=sys.stderr, flush=True)


def _open(url: LinkUrl, now_s: float) -> LinkTransport:
    if url.scheme == "udp":
        return _UdpListenPeers(url)
    return open_link(url, now_s, _log_stderr)


class CameraStartError(Exception):
    """A socket could not be opened (the message says which)."""


class CameraRunner:
    def __init__(self, bridge: CameraBridge, links: list[LinkUrl], stats: Path | None) -> None:
        self.bridge = bridge
        self.stats_path = stats
        self.counters: Counter[str] = Counter()
        self.urls = {url.text: url for url in links}
        self.links: dict[str, LinkTransport] = {}
        """By URL text (the bridge's link names), once open."""
        self.stop = False
        self.opened = False

    def _stop(self, _signum: int, _frame: FrameType | None) -> None:
        self.stop = True

    def run(self) -> int:
        camera = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._open()
            signal.signal(signal.SIGINT, self._stop)
            signal.signal(signal.SIGTERM, self._stop)
            self._loop(camera)
        finally:
            if self.opened:
                self._write_stats()
            camera.close()
            for link in self.links.values():
                link.close()
        return 0

    def _open(self) -> None:
        now = time.monotonic()
        for text, url in self.urls.items():
            try:
                self.links[text] = _open(url, now)
            except LinkOpenError as exc:  # it names the host or the address
                raise CameraStartError(str(exc)) from None
        self.opened = True

    def _loop(self, camera: socket.socket) -> None:
        next_stats_s = 0.0
        while not self.stop:
            now = time.monotonic()
            due = self.bridge.next_timer()
            # A TCP link's socket comes and goes (and its descriptor number with it):
            # the poller is built afresh each round from what each link wants now.
            poller = select.poll()
            by_fd: dict[int, LinkTransport] = {}
            for link in self.links.values():
                link_due = link.next_timer_s()
                if link_due is not None and link_due <= now:
                    link.handle_timer(now)  # TCP: connect again
                    link_due = link.next_timer_s()
                if link_due is not None:
                    due = min(due, link_due)
                wanted = link.poll_registration()
                if wanted is not None:
                    poller.register(*wanted)
                    by_fd[wanted[0]] = link
            wait_s = min(POLL_S, max(0.0, due - now))
            for fd, _events in poller.poll(wait_s * 1000.0):
                link = by_fd[fd]
                self._read(link)
                self._send(camera, time.monotonic())
            now = time.monotonic()
            self.bridge.handle_timer(now)
            self._send(camera, now)
            if self.stats_path is not None and now >= next_stats_s:
                next_stats_s = now + STATS_PERIOD_S
                self._write_stats()

    def _read(self, link: LinkTransport) -> None:
        """What waits on ``link`` (at most ``READS_PER_WAKE`` reads), to the bridge."""
        text = str(link.url)
        for _ in range(READS_PER_WAKE):
            now = time.monotonic()
            try:
                data = link.receive(now)
            except OSError as exc:  # e.g. ECONNREFUSED from an earlier udpout send
                link.counters[f"receive_errors_{_errno_name(exc.errno)}"] += 1
                return
            if data is None:
                return
            link.counters["received_bytes"] += len(data)
            self.bridge.receive(text, data, now)

    def _send(self, camera: socket.socket, now: float) -> None:
        for out in self.bridge.take_outgoing():
            if isinstance(out, ToVehicle):
                link = self.links[out.link]
                if not link.send(out.data, now):
                    link.counters["send_errors"] += 1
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
