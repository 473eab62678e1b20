"""Lines on a control pipe, read without blocking.

``formation run`` talks to the processes it starts over their standard input and
output, one line per message: the plant reads ``died SYSID [RESTART_AFTER_S]`` and
prints ``event ...`` and ``progress ...``; a companion worker reads ``kill SYSID``.
Shared, like the rest of this package, by the plant, the companions and ``formation``.
"""

from __future__ import annotations

import os


class PipeLines:
    """Whole lines from a pipe whose descriptor is set non-blocking here."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)
        self._partial = b""
        self.closed = False
        """The pipe has ended (its writer closed it, or reading failed)."""

    def read(self) -> list[str]:
        """The whole lines that have arrived (none if nothing is waiting)."""
        lines: list[str] = []
        while not self.closed:
            try:
                chunk = os.read(self.fd, 65536)
            except BlockingIOError:
                break
            except OSError:
                chunk = b""
            if not chunk:
                self.closed = True
                break
            *whole, self._partial = (self._partial + chunk).split(b"\n")
            lines += [line.decode("utf-8", errors="replace") for line in whole]
        return lines
