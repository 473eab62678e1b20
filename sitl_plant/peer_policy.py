"""Which address speaks for a vehicle's companion on its UDP link (issue 14). Pure:
addresses and times in, decisions out; the runner holds the sockets.

A real autopilot's UDP endpoint answers whoever talked last; here the first sender
whose datagram held a valid message from the companion becomes the companion's
address, telemetry goes there, and setpoints and commands are taken from there only:

* on a **signed** link every datagram is looked at (the plant's signature check
  decides what is applied), and a validly signed one makes its sender the
  companion's address -- a companion that restarts comes from a new port, and
  holds the key;
* on an **unsigned** link a datagram from another address is refused (and
  counted) until the companion's address has been silent for the vehicle's
  setpoint timeout (its failsafe time: a companion that restarts on a new port is
  taken after that), or at once once supervision says the companion died;
* with a **configured** address (``vehicles[i].companion_address``, ``pinned``),
  signed or not, only datagrams from that address are looked at, from the start,
  and no other is ever learnt (a companion that restarts must come from it again);
  while its host name does not resolve, none is. When the name resolves elsewhere
  (the runner looks it up again) the configured address moves there. A TCP
  client is taken only from the configured address's host (its port is
  ephemeral: any process of that host).

Times are simulation time (the plant's steps; in real time, the wall clock's).
"""

from __future__ import annotations

Address = tuple[str, int]


class CompanionAddress:
    """The companion's address of one vehicle's UDP link."""

    __slots__ = ("_last_heard_s", "_signed", "_silence_s", "address", "configured", "pinned")

    def __init__(
        self,
        signed: bool,
        silence_s: float,
        configured: Address | None = None,
        *,
        pinned: bool = False,
    ) -> None:
        self._signed = signed
        self._silence_s = silence_s
        self.pinned = pinned or configured is not None
        """The scenario names the companion's address: no other is ever learnt."""
        self.configured = configured
        """That address, resolved (None while its name does not resolve)."""
        self.address: Address | None = configured
        self._last_heard_s = 0.0

    def admits(self, sender: Address, now_s: float) -> bool:
        """May the plant look at a datagram from ``sender`` now?"""
        if self.pinned:
            return sender == self.configured
        if self._signed or self.address is None or sender == self.address:
            return True
        return now_s - self._last_heard_s >= self._silence_s

    def admits_host(self, host: str) -> bool:
        """May a TCP client connecting from ``host`` (an IP address) speak on the link?"""
        return not self.pinned or (self.configured is not None and host == self.configured[0])

    def configure(self, address: Address) -> None:
        """The configured address resolved (again) to ``address``: the companion's
        address moves there."""
        assert self.pinned, "only a configured address is looked up again"
        self.configured = self.address = address

    def heard(self, sender: Address, now_s: float) -> None:
        """A datagram from ``sender`` (one it admits) held messages that speak for the
        companion."""
        self.address = sender
        self._last_heard_s = now_s

    def forget(self) -> None:
        """The companion died: the next one is taken from wherever it speaks (from the
        configured address, if there is one)."""
        self.address = self.configured
