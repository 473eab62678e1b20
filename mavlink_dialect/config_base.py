"""Validated configuration primitives shared by both ends of the wire.

The plant and the companion each define their configuration with these:
a strict, frozen pydantic base that refuses unknown keys, wrong types (no
"1.5" for a number, no 1 for a boolean), NaN and infinities; 3-vectors
written as YAML lists; UDP addresses; system ids.
"""

from __future__ import annotations

import ipaddress
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, field_validator

from mavlink_dialect import ports


def _three(value: Any) -> Any:
    if isinstance(value, list):
        value = tuple(value)
    if isinstance(value, tuple) and len(value) != 3:
        raise ValueError(f"expected 3 numbers, got {len(value)}")
    return value


Vec3 = Annotated[tuple[float, float, float], BeforeValidator(_three)]
_Positive = Annotated[float, Field(gt=0)]
_NonNegative = Annotated[float, Field(ge=0)]
PositiveVec3 = Annotated[tuple[_Positive, _Positive, _Positive], BeforeValidator(_three)]
NonNegativeVec3 = Annotated[
    tuple[_NonNegative, _NonNegative, _NonNegative], BeforeValidator(_three)
]
Port = Annotated[int, Field(ge=1, le=65535)]
SystemId = Annotated[int, Field(ge=1, le=250)]
"""Vehicle system ids; 251-255 are left to ground stations and tools."""


class Model(BaseModel):
    """Base of every configuration model: frozen, strict, no unknown keys."""

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        strict=True,
        allow_inf_nan=False,
        use_attribute_docstrings=True,
    )


class Address(Model):
    """A UDP address."""

    host: str = ports.DEFAULT_HOST
    """IPv4 address or host name."""
    port: Port

    @field_validator("host")
    @classmethod
    def _ipv4_or_name(cls, host: str) -> str:
        """What ``socket.gethostbyname`` can look up: an IPv6 literal never resolves
        there (every socket here is IPv4), and a name that is not valid IDNA or holds a
        NUL makes it raise something other than OSError."""
        try:
            literal = ipaddress.ip_address(host)
        except ValueError:
            literal = None
        if literal is not None and literal.version != 4:
            raise ValueError(f"{host!r}: an IPv6 address (these sockets are IPv4)")
        if not host or "\0" in host:
            raise ValueError("empty host name, or one with a NUL")
        try:
            host.encode("idna")
        except UnicodeError as exc:
            raise ValueError(f"{host!r} is not a valid host name ({exc})") from None
        return host


class HomeConfig(Model):
    """Where NED's origin is on the WGS-84 ellipsoid (for GLOBAL_POSITION_INT)."""

    lat_deg: float = Field(default=47.397742, ge=-90, le=90)
    lon_deg: float = Field(default=8.545594, ge=-180, le=180)
    alt_m: float = 488.0
    """Altitude above mean sea level of NED's origin."""


AutopilotKind = Literal["generic", "ardupilot", "px4"]
"""Which autopilot a vehicle is, or a companion speaks to (``docs/autopilots.md``):
``generic`` -- this project's acceleration setpoints (SET_POSITION_TARGET_LOCAL_NED,
type_mask 3135); ``ardupilot`` -- ArduPlane in GUIDED (SET_ATTITUDE_TARGET roll and the
GUIDED_CHANGE_SPEED / _ALTITUDE commands); ``px4`` -- PX4 fixed-wing offboard (position,
velocity and acceleration, type_mask 3072)."""
