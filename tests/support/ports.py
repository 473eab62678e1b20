"""Blocks of free UDP (and TCP) ports on 127.0.0.1, so that tests never collide.

The blocks lie below the kernel's ephemeral range: a port that is free when it is handed
out must still be free when the process it is meant for binds it, and any socket the test
or its processes open without a port (a ``udpout`` link, a ground-station client) takes
one from the ephemeral range. A block inside that range was once taken that way between
the check and the bind (CI: a companion's "cannot bind ... Address already in use").
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

_rng = random.Random()
_handed_out: set[int] = set()
_EPHEMERAL_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")


def ephemeral_low(default: int = 32768) -> int:
    """The first port of the kernel's ephemeral range (Linux's default where unreadable)."""
    try:
        return int(_EPHEMERAL_RANGE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return default


def free_udp_block(count: int, low: int = 20000, high: int | None = None) -> int:
    """First port of ``count`` consecutive UDP ports that are free right now, in
    [low, high); ``high`` defaults to the start of the ephemeral range."""
    if high is None:
        high = ephemeral_low()
    if high - low < 4 * count:  # an unusual ephemeral range: use what lies below it
        low = max(1024, high - 8 * count)
    for _ in range(200):
        base = _rng.randrange(low, high - count)
        block = range(base, base + count)
        if _handed_out.intersection(block):
            continue
        socks = []
        try:
            for port in block:
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(sock)
                sock.bind(("127.0.0.1", port))
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
        _handed_out.update(block)
        return base
    raise RuntimeError(f"no block of {count} free UDP ports")


def free_port_block(count: int) -> int:
    """First of ``count`` consecutive ports free for both UDP and TCP right now."""
    for _ in range(50):
        base = free_udp_block(count)
        socks = [socket.socket(socket.AF_INET, socket.SOCK_STREAM) for _ in range(count)]
        try:
            for port, sock in enumerate(socks, start=base):
                sock.bind(("127.0.0.1", port))
        except OSError:
            continue
        else:
            return base
        finally:
            for sock in socks:
                sock.close()
    raise RuntimeError(f"no block of {count} ports free for UDP and TCP")
