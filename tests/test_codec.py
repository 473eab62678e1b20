"""The I/O-free MAVLink 2 codec: round trips, sequence numbers, bad input, signing."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavlink_dialect.codec import DecodeErrorKind, MavCodec, Signing
from mavlink_dialect.generated import formation as mavlink

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def heartbeat() -> object:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 0, 3
    )


def test_round_trip_keeps_fields_and_source() -> None:
    sender, receiver = MavCodec(7, 1), MavCodec(255, 190)
    decoded = receiver.decode(sender.encode(heartbeat()))
    assert decoded.errors == []
    (msg,) = decoded.messages
    assert msg.get_type() == "HEARTBEAT"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (7, 1)
    assert msg.type == mavlink.MAV_TYPE_FIXED_WING
    assert msg.mavlink_version == 3


def test_sequence_numbers_count_and_wrap() -> None:
    sender, receiver = MavCodec(1, 1), MavCodec(2, 1)
    seqs = [receiver.decode(sender.encode(heartbeat())).messages[0].get_seq() for _ in range(300)]
    assert seqs[:3] == [0, 1, 2]
    assert seqs[255:258] == [255, 0, 1]
    assert receiver.frames_lost == 0


def test_gaps_in_sequence_are_counted_as_lost_frames() -> None:
    sender, receiver = MavCodec(1, 1), MavCodec(2, 1)
    frames = [sender.encode(heartbeat()) for _ in range(10)]
    for frame in frames[:3] + frames[7:]:
        receiver.decode(frame)
    assert receiver.frames_lost == 4


def test_several_frames_in_one_datagram() -> None:
    sender, receiver = MavCodec(1, 1), MavCodec(2, 1)
    datagram = b"".join(sender.encode(heartbeat()) for _ in range(5))
    decoded = receiver.decode(datagram)
    assert [m.get_seq() for m in decoded.messages] == [0, 1, 2, 3, 4]
    assert decoded.errors == []


def test_garbage_is_counted_and_a_following_frame_still_decodes() -> None:
    sender, receiver = MavCodec(1, 1), MavCodec(2, 1)
    decoded = receiver.decode(b"hello world" + sender.encode(heartbeat()))
    assert [m.get_type() for m in decoded.messages] == ["HEARTBEAT"]
    assert [e.kind for e in decoded.errors] == [DecodeErrorKind.BAD_PREFIX]
    assert receiver.error_counts[DecodeErrorKind.BAD_PREFIX] == 1


def test_truncated_frame_is_counted_and_does_not_poison_the_next_datagram() -> None:
    sender, receiver = MavCodec(1, 1), MavCodec(2, 1)
    frame = sender.encode(heartbeat())
    decoded = receiver.decode(frame[:-3])
    assert decoded.messages == []
    assert [e.kind for e in decoded.errors] == [DecodeErrorKind.TRUNCATED]
    assert [m.get_type() for m in receiver.decode(sender.encode(heartbeat())).messages] == [
        "HEARTBEAT"
    ]


def test_bad_crc_is_counted() -> None:
    sender, receiver = MavCodec(1, 1), MavCodec(2, 1)
    frame = bytearray(sender.encode(heartbeat()))
    frame[12] ^= 0x55
    decoded = receiver.decode(bytes(frame))
    assert decoded.messages == []
    assert [e.kind for e in decoded.errors] == [DecodeErrorKind.BAD_CRC]


def test_mavlink1_frames_are_refused() -> None:
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = heartbeat().pack(v1, force_mavlink1=True)  # type: ignore[attr-defined]
    assert frame[0] == 0xFE
    decoded = MavCodec(2, 1).decode(frame)
    assert decoded.messages == []
    assert [e.kind for e in decoded.errors] == [DecodeErrorKind.MAVLINK1]


def test_message_of_another_dialect_is_counted() -> None:
    # A well-formed MAVLink 2 frame with a message id the dialect lacks.
    msg_id, payload = 60_000, b"\x01\x02\x03"
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 1, msg_id & 0xFFFF, msg_id >> 16
    )
    decoded = MavCodec(2, 1).decode(header + payload + b"\x00\x00")
    assert decoded.messages == []
    assert [e.kind for e in decoded.errors] == [DecodeErrorKind.UNKNOWN_MESSAGE]


def test_signed_frames_are_accepted_with_the_right_key() -> None:
    sender = MavCodec(1, 1, Signing(KEY, link_id=3, initial_timestamp=1000))
    receiver = MavCodec(2, 1, Signing(KEY, initial_timestamp=1000))
    frame = sender.encode(heartbeat())
    assert len(frame) == len(MavCodec(1, 1).encode(heartbeat())) + 13
    decoded = receiver.decode(frame)
    assert decoded.errors == []
    assert decoded.messages[0].get_signed()


@pytest.mark.parametrize(
    "sender_signing",
    [None, Signing(OTHER_KEY, initial_timestamp=1000)],
    ids=["unsigned", "wrong-key"],
)
def test_unsigned_or_wrongly_signed_frames_are_refused(sender_signing: Signing | None) -> None:
    receiver = MavCodec(2, 1, Signing(KEY, initial_timestamp=1000))
    decoded = receiver.decode(MavCodec(1, 1, sender_signing).encode(heartbeat()))
    assert decoded.messages == []
    assert [e.kind for e in decoded.errors] == [DecodeErrorKind.BAD_SIGNATURE]


def test_allowed_unsigned_messages_pass() -> None:
    receiver = MavCodec(
        2,
        1,
        Signing(KEY, allow_unsigned_msg_ids=frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT})),
    )
    decoded = receiver.decode(MavCodec(1, 1).encode(heartbeat()))
    assert [m.get_type() for m in decoded.messages] == ["HEARTBEAT"]


def test_signing_key_must_have_32_bytes() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        Signing(b"short")


@given(st.binary(max_size=600))
def test_arbitrary_bytes_never_raise_and_every_byte_is_accounted(data: bytes) -> None:
    receiver = MavCodec(2, 1)
    decoded = receiver.decode(data)
    assert receiver.messages_received == len(decoded.messages)
    assert receiver.errors_total == len(decoded.errors)
    if data and data[0] not in (0xFD, 0xFE):
        assert decoded.errors, "leading garbage must be reported"


@given(st.binary(max_size=64).filter(lambda b: 0xFD not in b and 0xFE not in b))
def test_a_frame_after_any_garbage_is_recovered(garbage: bytes) -> None:
    sender, receiver = MavCodec(1, 1), MavCodec(2, 1)
    decoded = receiver.decode(garbage + sender.encode(heartbeat()))
    assert [m.get_type() for m in decoded.messages] == ["HEARTBEAT"]
