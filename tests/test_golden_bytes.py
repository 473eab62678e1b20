"""Golden bytes: the wire layout of every dialect message, checked independently.

Each fixed example in ``data/golden_frames.json`` must encode to exactly the
pinned bytes. The layout is checked without pymavlink too: the header and
payload are unpacked with ``struct`` in MAVLink 2 wire order (fields sorted
by type size) and the CRC, CRC_EXTRA included, is recomputed here.
"""

from __future__ import annotations

import json
import math
import struct
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generate import DIALECT_XML
from mavlink_dialect.generated import formation as mavlink

GOLDEN = json.loads((Path(__file__).parent / "data" / "golden_frames.json").read_text())
XML_MESSAGES = {m.attrib["name"]: m for m in ET.parse(DIALECT_XML).getroot().iter("message")}
STRUCT_CODE = {"uint64_t": "Q", "uint32_t": "I", "uint8_t": "B", "float": "f", "uint16_t": "H"}
SIZE = {"Q": 8, "I": 4, "f": 4, "H": 2, "B": 1}


def x25(data: bytes, crc: int = 0xFFFF) -> int:
    for byte in data:
        tmp = byte ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def wire_fields(name: str) -> list[tuple[str, str, int]]:
    """(name, base type, array length) in MAVLink 2 wire order."""
    fields = []
    for f in XML_MESSAGES[name].findall("field"):
        base, _, rest = f.attrib["type"].partition("[")
        fields.append((f.attrib["name"], base, int(rest[:-1]) if rest else 1))
    return sorted(fields, key=lambda f: -SIZE[STRUCT_CODE[f[1]]])


def crc_extra(name: str) -> int:
    text = name + " "
    crc = x25(text.encode())
    for field, base, length in wire_fields(name):
        crc = x25(f"{base} {field} ".encode(), crc)
        if length > 1:
            crc = x25(bytes([length]), crc)
    return (crc & 0xFF) ^ (crc >> 8)


def build(name: str, fields: dict[str, Any]) -> Any:
    cls = mavlink.mavlink_map[int(XML_MESSAGES[name].attrib["id"])]
    return cls(**fields)


@pytest.mark.parametrize("case", GOLDEN, ids=lambda c: c["message"])
def test_fixed_example_encodes_to_the_pinned_bytes(case: dict[str, Any]) -> None:
    codec = MavCodec(case["system_id"], case["component_id"])
    frame = codec.encode(build(case["message"], case["fields"]))
    assert frame.hex() == case["frame_hex"]


@pytest.mark.parametrize("case", GOLDEN, ids=lambda c: c["message"])
def test_pinned_bytes_follow_the_mavlink2_layout(case: dict[str, Any]) -> None:
    frame = bytes.fromhex(case["frame_hex"])
    magic, length, incompat, compat, seq, sysid, compid, id_lo, id_hi = struct.unpack_from(
        "<BBBBBBBHB", frame
    )
    name = case["message"]
    assert (magic, incompat, compat, seq) == (0xFD, 0, 0, 0)
    assert (sysid, compid) == (case["system_id"], case["component_id"])
    assert id_lo | id_hi << 16 == int(XML_MESSAGES[name].attrib["id"])
    payload = frame[10 : 10 + length]
    (crc,) = struct.unpack_from("<H", frame, 10 + length)
    assert crc == x25(frame[1 : 10 + length] + bytes([crc_extra(name)]))
    layout = wire_fields(name)
    fmt = "<" + "".join(f"{n}{STRUCT_CODE[b]}" for _, b, n in layout)
    full = payload + bytes(struct.calcsize(fmt) - len(payload))  # MAVLink 2 trims zeros
    values = list(struct.unpack(fmt, full))
    for field, _, count in layout:
        got, values = values[:count], values[count:]
        want = case["fields"][field]
        want = want if isinstance(want, list) else [want]
        assert got == pytest.approx(want, rel=1e-6, nan_ok=True), field


@pytest.mark.parametrize("case", GOLDEN, ids=lambda c: c["message"])
def test_pinned_bytes_parse_back_to_the_fields(case: dict[str, Any]) -> None:
    (msg,) = MavCodec(9, 9).decode(bytes.fromhex(case["frame_hex"])).messages
    for field, want in case["fields"].items():
        assert getattr(msg, field) == pytest.approx(want, rel=1e-6, nan_ok=True), field


def field_strategy(base: str, length: int) -> st.SearchStrategy[Any]:
    scalar: st.SearchStrategy[Any]
    if base == "float":
        scalar = st.floats(width=32, allow_nan=False)
    else:
        scalar = st.integers(0, 2 ** (8 * SIZE[STRUCT_CODE[base]]) - 1)
    return st.lists(scalar, min_size=length, max_size=length) if length > 1 else scalar


def message_strategy(name: str) -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries({f: field_strategy(b, n) for f, b, n in wire_fields(name)})


@pytest.mark.parametrize("name", sorted(XML_MESSAGES))
def test_every_dialect_message_round_trips(name: str) -> None:
    @given(message_strategy(name))
    def round_trip(fields: dict[str, Any]) -> None:
        (msg,) = MavCodec(2, 1).decode(MavCodec(1, 1).encode(build(name, fields))).messages
        assert msg.get_type() == name
        for field, want in fields.items():
            assert getattr(msg, field) == want, field

    round_trip()


def test_nan_nis_survives_the_wire() -> None:
    case = next(c for c in GOLDEN if c["message"] == "FORMATION_STATUS")
    fields = dict(case["fields"], nis=math.nan)
    (msg,) = (
        MavCodec(2, 1).decode(MavCodec(1, 1).encode(build("FORMATION_STATUS", fields))).messages
    )
    assert math.isnan(msg.nis)
