"""Addresses by host name, looked up again while the run goes on: where the plant
sends each UAV's camera packets, and each configured ``companion_address``.

In docker compose a companion is ``companion-<sysid>``, and a container that restarts
or is disconnected and connected again to its network may come back with another
address: the name is resolved again every ``refresh_s`` of wall time (camera
destinations the first time once the companions are heard, when their containers run;
companion addresses from the plant's start, since their link waits for them). An
address given as an IP literal is used as it is. A name that does not resolve later
(the container is down) keeps its last address and is counted; at start it is an
error (``strict``), or else counted and left unresolved until a later look-up finds it.
No I/O here but the resolver passed in; time is passed in.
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


class ResolvedAddresses:
    """Each address's host name resolved, and resolved again every ``refresh_s``."""

    def __init__(
        self,
        addresses: Sequence[Address],
        resolve: Callable[[str], str],
        refresh_s: float = REFRESH_S,
    ) -> None:
        self.addresses = tuple(addresses)
        self._resolve = resolve
        self.refresh_s = refresh_s
        self.resolved: list[tuple[str, int] | None] = []
        """None: not resolved yet (only after a start that is not strict)."""
        self._next_s = 0.0
        self.changes = 0
        """Names that resolved to another address than before."""
        self.failures = 0
        """Look-ups that failed (the last address was kept; at a start that is not
        strict, none was there)."""

    def start(self, now_s: float, strict: bool = True) -> list[int]:
        """Resolve every address; the indices resolved. ``strict``: an OSError of the
        resolver propagates; else that address stays None and is counted."""
        self.resolved = []
        for address in self.addresses:
            try:
                self.resolved.append((self._lookup(address.host), address.port))
            except OSError:
                if strict:
                    raise
                self.resolved.append(None)
                self.failures += 1
        self._next_s = now_s + self.refresh_s
        return [i for i, r in enumerate(self.resolved) if r is not None]

    def _lookup(self, host: str) -> str:
        """The resolver's answer; any error of it (a name the configuration let through
        that the resolver refuses with a ValueError) as the OSError a failed look-up is."""
        try:
            return self._resolve(host)
        except ValueError as exc:
            raise OSError(f"{host!r}: {exc}") from None

    def __getitem__(self, index: int) -> tuple[str, int] | None:
        return self.resolved[index]

    def refresh(self, now_s: float) -> list[int]:
        """Look the names up again when it is time to; the indices whose address
        changed (or was found for the first time)."""
        if not self.resolved or now_s < self._next_s:
            return []
        self._next_s = now_s + self.refresh_s
        changed = []
        for i, address in enumerate(self.addresses):
            previous = self.resolved[i]
            if previous is not None and _is_literal(address.host):
                continue
            try:
                host = self._lookup(address.host)
            except OSError:
                self.failures += 1
                continue
            if previous is None or host != previous[0]:
                self.resolved[i] = (host, address.port)
                self.changes += previous is not None
                changed.append(i)
        return changed
