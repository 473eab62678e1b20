"""An independent MAVLink client for tests: pymavlink's mavutil with the formation dialect.

The project's own code uses only the generated codec; tests talk to it
through mavutil, a different stack, the way users' tools would.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from pymavlink.dialects import v20

from mavlink_dialect.generated import formation as _dialect

# mavutil.set_dialect imports pymavlink.dialects.v20.<name>; point it at the
# generated module instead of letting it generate one into site-packages.
sys.modules.setdefault("pymavlink.dialects.v20.formation", _dialect)
v20.formation = _dialect  # type: ignore[attr-defined]

mavutil.set_dialect("formation")
mavlink = _dialect


def connect(url: str, source_system: int = 255, source_component: int = 190) -> Any:
    """A mavutil connection, e.g. ``udpout:127.0.0.1:14540`` or ``udpin:127.0.0.1:15540``."""
    return mavutil.mavlink_connection(
        url, source_system=source_system, source_component=source_component, dialect="formation"
    )


def _field(msg: Any, name: str) -> Any:
    """A field, or the value of a getter such as ``get_srcSystem``."""
    value = getattr(msg, name, None)
    return value() if callable(value) else value


def wait_for(conn: Any, msg_type: str | list[str], timeout_s: float = 10.0, **match: Any) -> Any:
    """The next message of ``msg_type`` whose fields (or getters: ``get_srcSystem=2``)
    equal ``match``; fails at the deadline."""
    deadline = time.monotonic() + timeout_s
    types = [msg_type] if isinstance(msg_type, str) else msg_type
    while (remaining := deadline - time.monotonic()) > 0:
        msg = conn.recv_match(type=types, blocking=True, timeout=min(remaining, 0.5))
        if msg is not None and all(_field(msg, k) == v for k, v in match.items()):
            return msg
    raise AssertionError(f"no {types} matching {match} within {timeout_s} s")


def announce(conn: Any, timeout_s: float = 20.0, until: str = "HEARTBEAT") -> Any:
    """Send HEARTBEATs as an onboard controller until the peer sends ``until``.

    The plant only answers a companion it has heard, and it may still be
    starting: keep announcing, as real clients do.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        conn.mav.heartbeat_send(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )
        msg = conn.recv_match(type=until, blocking=True, timeout=0.2)
        if msg is not None:
            return msg
    raise AssertionError(f"no {until} within {timeout_s} s")


@contextlib.contextmanager
def connected(url: str, source_system: int = 255, source_component: int = 190) -> Iterator[Any]:
    """``connect`` as a context manager that always closes the connection."""
    conn = connect(url, source_system, source_component)
    try:
        yield conn
    finally:
        conn.close()
