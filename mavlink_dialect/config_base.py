"""Validated configuration primitives shared by both ends of the wire.

The plant and the companion each define their configuration with these:
a strict, frozen pydantic base that refuses unknown keys, wrong types (no
"1.5" for a number, no 1 for a boolean), NaN and infinities; 3-vectors
written as YAML lists; UDP addresses; system ids.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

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
