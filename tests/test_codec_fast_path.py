"""The codec's fast framing against pymavlink's own code, on every message and on bad bytes.

The reference for encoding is the generated ``msg.pack(mav)``; for decoding
it is a plain ``MAVLink(None)`` parser with robust parsing, and, for the
codec's error classification and counters, the codec's own pymavlink path
(``_decode_with_pymavlink``, which signed links still use).
"""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import pytest
from fastcrc.crc16 import mcrf4xx
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_dialect.codec import DecodeErrorKind, MavCodec, Signing
from mavlink_dialect.framing import LAYOUTS, layout_of
from mavlink_dialect.generated import formation as mavlink

MESSAGES = sorted(mavlink.mavlink_map.values(), key=lambda cls: cls.id)
V1_MESSAGES = [cls for cls in MESSAGES if cls.id < 256]
KEY = bytes(range(32))
HOT = {
    "HEARTBEAT",
    "LOCAL_POSITION_NED",
    "ATTITUDE",
    "CAMERA_RELATIVE_BEARING",
    "SET_POSITION_TARGET_LOCAL_NED",
    "FORMATION_STATUS",
    "STATUSTEXT",
    "PARAM_VALUE",
}
"""The messages the formation sends all the time, or whose fields are unusual: tried harder."""
INT_BITS = {"int8_t": 8, "int16_t": 16, "int32_t": 32, "int64_t": 64}
UINT_BITS = {"uint8_t": 8, "uint16_t": 16, "uint32_t": 32, "uint64_t": 64}

KNOWN_IDS = st.sampled_from(sorted(mavlink.mavlink_map))


# -- strategies -----------------------------------------------------------------


def scalar(field_type: str) -> st.SearchStrategy[Any]:
    if field_type == "float":
        return st.floats(width=32)  # NaN and infinities included
    if field_type == "double":
        return st.floats()
    if field_type in UINT_BITS:
        return st.integers(0, 2 ** UINT_BITS[field_type] - 1)
    bits = INT_BITS[field_type]
    return st.integers(-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)


def field_value(cls: type[Any], name: str) -> st.SearchStrategy[Any]:
    field_type = cls.fieldtypes[cls.fieldnames.index(name)]
    length = cls.array_lengths[cls.ordered_fieldnames.index(name)]
    if field_type == "char":
        # Any bytes: NULs inside, non-ASCII, shorter or exactly as long as the field.
        return st.binary(max_size=length)
    if length == 0:
        return scalar(field_type)
    elements = st.lists(scalar(field_type), min_size=length, max_size=length)
    return st.one_of(elements, elements.map(tuple))


def field_values(cls: type[Any]) -> st.SearchStrategy[tuple[Any, ...]]:
    """All fields of ``cls`` in declared order (its ``__init__`` parameters)."""
    return st.tuples(*(field_value(cls, name) for name in cls.fieldnames))


def required_count(cls: type[Any]) -> int:
    return len(cls.fieldnames) - len(cls.__init__.__defaults__ or ())


# -- the reference ----------------------------------------------------------------


def pymavlink_encoder(sysid: int, compid: int, seq: int = 0) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return mav


def pymavlink_parse(data: bytes) -> list[Any]:
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    return mav.parse_buffer(data) or []


def same(a: Any, b: Any) -> bool:
    """Equal and of the same type, with NaN equal to NaN and containers compared deeply."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, mavlink.MAVLink_header):
        return vars(a) == vars(b)
    return bool(a == b)


def assert_same_message(fast: Any, ref: Any) -> None:
    """Same class, same attributes in the same order, same answers to every getter."""
    assert type(fast) is type(ref)
    assert list(vars(fast)) == list(vars(ref))
    for name, value in vars(ref).items():
        assert same(getattr(fast, name), value), name
    for getter in (
        "get_type",
        "get_msgId",
        "get_srcSystem",
        "get_srcComponent",
        "get_seq",
        "get_signed",
        "get_link_id",
        "get_crc",
        "get_fieldnames",
        "get_msgbuf",
        "get_payload",
    ):
        assert same(getattr(fast, getter)(), getattr(ref, getter)()), getter
    assert vars(fast.get_header()) == vars(ref.get_header())
    fast_dict, ref_dict = fast.to_dict(), ref.to_dict()
    assert list(fast_dict) == list(ref_dict)
    assert all(same(fast_dict[k], v) for k, v in ref_dict.items())


def assert_same_decoding(data: bytes, fast: MavCodec, ref: MavCodec) -> None:
    got, want = fast.decode(data), ref._decode_with_pymavlink(data)
    assert got.errors == want.errors
    assert len(got.messages) == len(want.messages)
    for fast_msg, ref_msg in zip(got.messages, want.messages, strict=True):
        assert_same_message(fast_msg, ref_msg)
    assert fast.error_counts == ref.error_counts
    assert fast.messages_received == ref.messages_received
    assert fast.frames_lost == ref.frames_lost


# -- every message of the dialect -----------------------------------------------


def test_every_dialect_message_has_a_layout() -> None:
    layouts = {msg_id: layout_of(msg_id) for msg_id in mavlink.mavlink_map}
    assert all(layout is not None for layout in layouts.values())
    assert set(LAYOUTS) == set(mavlink.mavlink_map)  # every one built and kept
    assert mavlink.MAVLINK_MSG_ID_CAMERA_RELATIVE_BEARING in LAYOUTS
    assert mavlink.MAVLINK_MSG_ID_FORMATION_STATUS in LAYOUTS
    assert layout_of(2**24 - 1) is None


@pytest.mark.parametrize("cls", MESSAGES, ids=lambda cls: cls.msgname)
def test_every_message_frames_and_parses_as_pymavlink_does(cls: type[Any]) -> None:
    @settings(max_examples=40 if cls.msgname in HOT else 4, deadline=None)
    @given(
        values=field_values(cls),
        sysid=st.integers(0, 255),
        compid=st.integers(0, 255),
        seq=st.integers(0, 255),
    )
    def check(values: tuple[Any, ...], sysid: int, compid: int, seq: int) -> None:
        ref_msg = cls(*values)
        want = ref_msg.pack(pymavlink_encoder(sysid, compid, seq))

        codec = MavCodec(sysid, compid)
        codec._mav.seq = seq  # start mid-sequence, as after `seq` frames
        msg = cls(*values)
        assert codec.encode(msg) == want
        assert_same_message(msg, ref_msg)  # pack's side effects: header, buffer, CRC
        assert codec.sequence == (seq + 1) & 0xFF

        codec._mav.seq = seq
        assert codec.encode_fields(cls.id, *values) == want

        (ref,) = pymavlink_parse(want)
        (got,) = MavCodec(9, 9).decode(want).messages
        assert_same_message(got, ref)

    check()


@pytest.mark.parametrize("cls", [c for c in MESSAGES if required_count(c) < len(c.fieldnames)])
def test_extension_fields_may_be_left_out(cls: type[Any]) -> None:
    @settings(max_examples=2, deadline=None)
    @given(values=field_values(cls))
    def check(values: tuple[Any, ...]) -> None:
        base = values[: required_count(cls)]
        want = cls(*base).pack(pymavlink_encoder(1, 1))
        assert MavCodec(1, 1).encode_fields(cls.id, *base) == want

    check()


def test_encode_fields_takes_arrays_as_any_sequence_and_chars_as_bytes() -> None:
    fields = (123, 1, 2, [1.0, 2.0, 3.0], (4.0, 5.0, 6.0), 0.5, 0.25, math.nan)
    fields += (np.array([7.0, 8.0, 9.0], dtype=np.float32), 20.0, 0.1, 0.0, 0.0, 0.0, 0.0)
    fields += ((0.5, -0.1, 0.2), 150, 3)
    want = mavlink.MAVLink_formation_status_message(*fields).pack(pymavlink_encoder(1, 1))
    msg_id = mavlink.MAVLINK_MSG_ID_FORMATION_STATUS
    assert MavCodec(1, 1).encode_fields(msg_id, *fields) == want

    text = mavlink.MAVLink_statustext_message(4, b"ready to fly")
    want = text.pack(pymavlink_encoder(1, 1))
    assert (
        MavCodec(1, 1).encode_fields(mavlink.MAVLINK_MSG_ID_STATUSTEXT, 4, b"ready to fly") == want
    )
    (msg,) = MavCodec(2, 1).decode(want).messages
    assert msg.text == "ready to fly"  # char[] as str, as pymavlink gives it


def test_encode_fields_refuses_misuse() -> None:
    codec = MavCodec(1, 1)
    with pytest.raises(ValueError, match="not in the formation dialect"):
        codec.encode_fields(60_000, 1)
    with pytest.raises(TypeError, match="HEARTBEAT"):
        codec.encode_fields(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1, 2, 3)
    with pytest.raises(struct.error):
        codec.encode_fields(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 256, 0, 0, 0, 0, 3)
    assert codec.sequence == 0  # nothing was sent


def test_encode_and_encode_fields_share_one_sequence() -> None:
    codec, mav = MavCodec(3, 1), pymavlink_encoder(3, 1)
    fields = (mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 0, 3)
    for i in range(300):
        msg = mavlink.MAVLink_heartbeat_message(*fields)
        want = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        if i % 2:
            got = codec.encode(mavlink.MAVLink_heartbeat_message(*fields))
        else:
            got = codec.encode_fields(mavlink.MAVLINK_MSG_ID_HEARTBEAT, *fields)
        assert got == want
        assert got[4] == i & 0xFF


# -- bad bytes: classified exactly as the pymavlink path does -------------------


def any_frame() -> st.SearchStrategy[bytes]:
    """A valid MAVLink 2 frame of any dialect message from any source."""
    return st.sampled_from(MESSAGES).flatmap(
        lambda cls: st.tuples(
            field_values(cls), st.integers(0, 255), st.integers(0, 255), st.integers(0, 255)
        ).map(lambda a: cls(*a[0]).pack(pymavlink_encoder(a[1], a[2], a[3])))
    )


def v1_frame() -> st.SearchStrategy[bytes]:
    return st.sampled_from(V1_MESSAGES).flatmap(
        lambda cls: field_values(cls).map(
            lambda v: cls(*v).pack(pymavlink_encoder(5, 1), force_mavlink1=True)
        )
    )


def signed_frame() -> st.SearchStrategy[bytes]:
    def sign(frame: bytes) -> bytes:
        (msg,) = pymavlink_parse(frame)
        mav = pymavlink_encoder(6, 1)
        mav.signing.secret_key = KEY
        mav.signing.sign_outgoing = True
        packed: bytes = msg.pack(mav)
        return packed

    return any_frame().map(sign)


def hand_made(msg_id: int, payload: bytes, flags: int = 0, compat: int = 0) -> bytes:
    """A MAVLink 2 frame with any payload, id and flags, and the CRC its id calls for."""
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), flags, compat, 0, 7, 1, msg_id & 0xFFFF, msg_id >> 16
    )
    cls = mavlink.mavlink_map.get(msg_id)
    extra = bytes((0 if cls is None else cls.crc_extra,))
    return header + payload + struct.pack("<H", mcrf4xx(header[1:] + payload + extra))


@st.composite
def hand_made_frame(draw: st.DrawFn) -> bytes:
    """Payloads shorter and longer than the message, unknown ids, odd flags, bad CRCs."""
    known = draw(st.booleans())
    frame = bytearray(
        hand_made(
            draw(
                st.sampled_from(sorted(mavlink.mavlink_map)) if known else st.integers(0, 2**24 - 1)
            ),
            draw(st.binary(max_size=255)),
            flags=draw(st.sampled_from([0, 0, 0, 2, 0x80])),
            compat=draw(st.integers(0, 255)),
        )
    )
    if draw(st.booleans()):
        frame[-2] ^= draw(st.integers(1, 255))
    return bytes(frame)


def chunk() -> st.SearchStrategy[bytes]:
    markers = st.lists(st.sampled_from([0xFD, 0xFE, 0x00, 0x01, 0x55]), max_size=8).map(bytes)
    return st.one_of(
        any_frame(),
        v1_frame(),
        signed_frame(),
        hand_made_frame(),
        st.binary(max_size=16),
        markers,
    )


@st.composite
def datagram(draw: st.DrawFn) -> bytes:
    data = bytearray(b"".join(draw(st.lists(chunk(), max_size=4))))
    mutation = draw(st.sampled_from(["none", "truncate", "flip", "delete", "insert"]))
    if data and mutation != "none":
        at = draw(st.integers(0, len(data) - 1))
        if mutation == "truncate":
            del data[at:]
        elif mutation == "flip":
            data[at] ^= draw(st.integers(1, 255))
        elif mutation == "delete":
            del data[at]
        else:
            data.insert(at, draw(st.integers(0, 255)))
    return bytes(data)


@settings(max_examples=300, deadline=None)
@given(st.lists(datagram(), min_size=1, max_size=4))
def test_frames_garbage_truncations_and_corruptions_classify_as_before(
    datagrams: list[bytes],
) -> None:
    fast, ref = MavCodec(2, 1), MavCodec(2, 1)
    for data in datagrams:
        assert_same_decoding(data, fast, ref)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_classify_as_before(data: bytes) -> None:
    assert_same_decoding(data, MavCodec(2, 1), MavCodec(2, 1))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.sampled_from(range(12)), max_size=30))
def test_lost_reordered_and_repeated_frames_count_as_before(order: list[int]) -> None:
    senders = [MavCodec(1, 1), MavCodec(1, 2)]
    frames = [
        senders[i % 2].encode_fields(mavlink.MAVLINK_MSG_ID_ATTITUDE, i, 0.0, 0.1, 0.2, 0, 0, 0)
        for i in range(12)
    ]
    fast, ref = MavCodec(2, 1), MavCodec(2, 1)
    for i in order:
        assert_same_decoding(frames[i], fast, ref)


def test_known_quirks_are_kept() -> None:
    frame = MavCodec(1, 1).encode_fields(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1, 8, 0, 0, 4, 3)
    v1 = mavlink.MAVLink_heartbeat_message(1, 8, 0, 0, 4, 3).pack(
        pymavlink_encoder(1, 1), force_mavlink1=True
    )
    cases = {
        # A truncated frame is reported before everything else in the datagram.
        "truncated first": b"junk" + frame + frame[:-1],
        # A MAVLink 1 frame is skipped as a frame: what follows it still decodes.
        "v1 then v2": v1 + frame,
        # A payload longer than the message is cut, one shorter is zero-padded.
        "long payload": bytes(hand_made(mavlink.MAVLINK_MSG_ID_HEARTBEAT, bytes(range(20)))),
        "short payload": bytes(hand_made(mavlink.MAVLINK_MSG_ID_HEARTBEAT, b"\x01\x02")),
        "empty datagram": b"",
        "lone marker": b"\xfd",
    }
    for name, data in cases.items():
        fast, ref = MavCodec(2, 1), MavCodec(2, 1)
        assert_same_decoding(data, fast, ref)
        assert fast.decode(memoryview(data)) == fast.decode(bytearray(data)), name
    decoded = MavCodec(2, 1).decode(cases["truncated first"])
    assert [e.kind for e in decoded.errors] == [
        DecodeErrorKind.TRUNCATED,
        DecodeErrorKind.BAD_PREFIX,
    ]
    decoded = MavCodec(2, 1).decode(cases["v1 then v2"])
    assert [e.kind for e in decoded.errors] == [DecodeErrorKind.MAVLINK1]
    assert [m.get_type() for m in decoded.messages] == ["HEARTBEAT"]


def test_ignoring_crcs_goes_through_pymavlink(monkeypatch: pytest.MonkeyPatch) -> None:
    frame = bytearray(
        MavCodec(1, 1).encode_fields(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1, 8, 0, 0, 4, 3)
    )
    frame[-1] ^= 0xFF
    monkeypatch.setattr(mavlink, "MAVLINK_IGNORE_CRC", "1")
    assert_same_decoding(bytes(frame), MavCodec(2, 1), MavCodec(2, 1))
    assert [m.get_type() for m in MavCodec(2, 1).decode(bytes(frame)).messages] == ["HEARTBEAT"]


# -- signed links use pymavlink's code both ways --------------------------------


def test_signed_links_encode_fields_as_they_encode_messages() -> None:
    fields = (1, 8, 0, 0, 4, 3)
    by_object = MavCodec(1, 1, Signing(KEY, link_id=2, initial_timestamp=77))
    by_fields = MavCodec(1, 1, Signing(KEY, link_id=2, initial_timestamp=77))
    receiver = MavCodec(2, 1, Signing(KEY, initial_timestamp=77))
    for _ in range(3):
        frame = by_object.encode(mavlink.MAVLink_heartbeat_message(*fields))
        assert by_fields.encode_fields(mavlink.MAVLINK_MSG_ID_HEARTBEAT, *fields) == frame
        assert len(frame) == len(MavCodec(1, 1).encode_fields(0, *fields)) + 13
        (msg,) = receiver.decode(frame).messages
        assert msg.get_signed()
