"""Camera-to-setpoint latency is timed from the datagram's arrival, not from ``recv``."""

from __future__ import annotations

import socket
import struct
import time
from collections.abc import Iterator
from typing import Any

import pytest

from companion.runner import SO_TIMESTAMPNS, CameraSocket, kernel_arrival_ns, latency_us

TIMESPEC = struct.Struct("@ll")
WAIT_S = 0.03
"""How long a datagram waits in the socket before it is read."""


class ScriptedSocket:
    """A socket whose ``recvmsg`` returns given datagrams with given ancillary data."""

    def __init__(self, replies: list[tuple[bytes, list[tuple[int, int, bytes]]]]) -> None:
        self.replies = replies
        self.options: dict[tuple[int, int], int] = {}

    def setsockopt(self, level: int, option: int, value: int) -> None:
        self.options[level, option] = value

    def getsockopt(self, level: int, option: int) -> int:
        return self.options.get((level, option), 0)

    def recvmsg(self, size: int, ancbufsize: int) -> tuple[bytes, list[Any], int, Any]:
        if not self.replies:
            raise BlockingIOError
        data, ancdata = self.replies.pop(0)
        return data, ancdata if ancbufsize else [], 0, ("127.0.0.1", 1)


def stamp(seconds: int, nanoseconds: int) -> tuple[int, int, bytes]:
    assert SO_TIMESTAMPNS is not None
    return (socket.SOL_SOCKET, SO_TIMESTAMPNS, TIMESPEC.pack(seconds, nanoseconds))


needs_kernel_stamps = pytest.mark.skipif(
    SO_TIMESTAMPNS is None, reason="no SO_TIMESTAMPNS on this platform"
)


@needs_kernel_stamps
def test_the_kernel_stamp_is_read_from_the_ancillary_data() -> None:
    assert kernel_arrival_ns([stamp(1_700_000_000, 250_000)]) == 1_700_000_000_000_250_000
    other = (socket.SOL_SOCKET, 29, TIMESPEC.pack(5, 6))  # SO_TIMESTAMP: a timeval
    assert kernel_arrival_ns([other, stamp(7, 8)]) == 7_000_000_008
    assert kernel_arrival_ns([other]) is None
    assert kernel_arrival_ns([]) is None


@needs_kernel_stamps
def test_latency_is_from_the_injected_arrival_stamp_to_the_send() -> None:
    received_at = iter([9_999_000_000_000]).__next__  # recv returns much later: ignored
    camera = CameraSocket(
        ScriptedSocket([(b"frame", [stamp(1000, 250_000)])]),  # type: ignore[arg-type]
        wall_ns=received_at,
    )
    assert camera.stamp == "kernel_receive"
    received = camera.receive()
    assert received == (b"frame", 1_000_000_250_000)
    assert latency_us(received[1], 1_000_001_250_000) == 1000
    assert camera.unstamped == 0
    assert camera.receive() is None


def test_a_datagram_without_a_stamp_is_timed_at_recv_and_counted() -> None:
    camera = CameraSocket(
        ScriptedSocket([(b"a", []), (b"b", [])]),  # type: ignore[arg-type]
        kernel_timestamps=False,
        wall_ns=iter([5_000, 6_000]).__next__,
    )
    assert camera.stamp == "recv_return"
    assert camera.receive() == (b"a", 5_000)
    assert camera.receive() == (b"b", 6_000)
    assert camera.unstamped == 2


@needs_kernel_stamps
def test_a_kernel_socket_that_loses_a_stamp_falls_back_for_that_datagram() -> None:
    camera = CameraSocket(
        ScriptedSocket([(b"a", [])]),  # type: ignore[arg-type]
        wall_ns=lambda: 42,
    )
    assert camera.stamp == "kernel_receive"
    assert camera.receive() == (b"a", 42)
    assert camera.unstamped == 1


def test_a_clock_stepped_back_gives_no_latency() -> None:
    assert latency_us(2_000_000, 1_999_999) is None
    assert latency_us(2_000_000, 2_000_999) == 0


@pytest.fixture
def loopback_pair() -> Iterator[tuple[socket.socket, socket.socket]]:
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.setblocking(False)
    try:
        yield receiver, sender
    finally:
        receiver.close()
        sender.close()


@needs_kernel_stamps
def test_a_datagram_that_waited_is_stamped_when_it_arrived(
    loopback_pair: tuple[socket.socket, socket.socket],
) -> None:
    receiver, sender = loopback_pair
    camera = CameraSocket(receiver)
    assert camera.stamp == "kernel_receive"
    waits_ns = []
    # Up to three tries: under load the kernel may deliver a loopback datagram late (its
    # softirq deferred to ksoftirqd), and then it did arrive late -- once in a fresh
    # clone's CI here. Timed at recv, no try would show the wait.
    for _ in range(3):
        before = time.time_ns()
        sender.sendto(b"frame", receiver.getsockname())
        time.sleep(WAIT_S)
        received = camera.receive()
        read = time.time_ns()
        assert received is not None
        data, arrived = received
        assert data == b"frame"
        assert camera.unstamped == 0
        assert before <= arrived <= read
        waits_ns.append(read - arrived)
        if waits_ns[-1] >= WAIT_S * 1e9 * 0.9:
            break
    assert max(waits_ns) >= WAIT_S * 1e9 * 0.9, waits_ns
