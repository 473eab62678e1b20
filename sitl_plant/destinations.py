"""Where the plant sends each UAV's camera packets: addresses by host name, looked up
again while the run goes on.

In docker compose a companion is ``companion-<sysid>``, and a container that restarts
or is disconnected and connected again to its network may come back with another
address: the name is resolved again every ``refresh_s`` of wall time (the first time
once the companions are heard, when their containers run). An address given as an IP
literal is used as it is. A name that does not resolve later (the container is down)
keeps its last address and is counted; at start it is an error. No I/O here but the
resolver passed in; time is passed in.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Callable, Sequence

from mavlink_dialect.config_base import Address

REFRESH_S = 1.0


def _is_literal(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


class CameraDestinations:
    def __init__(
        self,
        addresses: Sequence[Address],
        resolve: Callable[[str], str],
        refresh_s: float = REFRESH_S,
    ) -> None:
        self.addresses = tuple(addresses)
        self._resolve = resolve
        self.refresh_s = refresh_s
        self.resolved: list[tuple[str, int]] = []
        self._next_s = 0.0
        self.changes = 0
        """Names that resolved to another address than before."""
        self.failures = 0
        """Lookups after the start that failed (the last address was kept)."""

    def start(self, now_s: float) -> None:
        """Resolve every destination; an OSError of the resolver propagates."""
        self.resolved = [(self._resolve(a.host), a.port) for a in self.addresses]
        self._next_s = now_s + self.refresh_s

    def __getitem__(self, index: int) -> tuple[str, int]:
        return self.resolved[index]

    def refresh(self, now_s: float) -> None:
        """Look the names up again when it is time to."""
        if not self.resolved or now_s < self._next_s:
            return
        self._next_s = now_s + self.refresh_s
        for i, address in enumerate(self.addresses):
            if _is_literal(address.host):
                continue
            try:
                host = self._resolve(address.host)
            except OSError:
                self.failures += 1
                continue
            if host != self.resolved[i][0]:
                self.resolved[i] = (host, address.port)
                self.changes += 1
