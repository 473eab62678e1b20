"""Blocks of free UDP (and TCP) ports on 127.0.0.1, so that tests never collide."""

from __future__ import annotations

import random
import socket

_rng = random.Random()
_handed_out: set[int] = set()


def free_udp_block(count: int, low: int = 20000, high: int = 60000) -> int:
    """First port of ``count`` consecutive UDP ports that are free right now."""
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
