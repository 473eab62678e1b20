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
    ("sender_signing", "kind"),
    [
        (None, DecodeErrorKind.UNSIGNED),
        (Signing(OTHER_KEY, initial_timestamp=1000), DecodeErrorKind.BAD_SIGNATURE),
    ],
    ids=["unsigned", "wrong-key"],
)
def test_unsigned_or_wrongly_signed_frames_are_refused_by_cause(
    sender_signing: Signing | None, kind: DecodeErrorKind
) -> None:
    receiver = MavCodec(2, 1, Signing(KEY, initial_timestamp=1000))
    decoded = receiver.decode(MavCodec(1, 1, sender_signing).encode(heartbeat()))
    assert decoded.messages == []
    assert [e.kind for e in decoded.errors] == [kind]
    assert receiver.error_counts == {kind: 1}


def test_a_replayed_frame_is_refused_and_newer_ones_pass() -> None:
    sender = MavCodec(1, 1, Signing(KEY, link_id=3, initial_timestamp=10_000))
    receiver = MavCodec(2, 1, Signing(KEY, initial_timestamp=10_000))
    first, second = sender.encode(heartbeat()), sender.encode(heartbeat())
    assert [m.get_type() for m in receiver.decode(first).messages] == ["HEARTBEAT"]
    assert len(receiver.decode(second).messages) == 1
    for old in (first, second):  # captured and sent again
        decoded = receiver.decode(old)
        assert decoded.messages == [] and [e.kind for e in decoded.errors] == [
            DecodeErrorKind.REPLAY
        ]
    assert len(receiver.decode(sender.encode(heartbeat())).messages) == 1
    # Streams are per (link id, system, component): another link id starts its own.
    other_link = MavCodec(1, 1, Signing(KEY, link_id=4, initial_timestamp=10_000))
    assert len(receiver.decode(other_link.encode(heartbeat())).messages) == 1


def test_a_new_stream_over_a_minute_behind_is_a_replay() -> None:
    minute = 6000 * 1000
    receiver = MavCodec(2, 1, Signing(KEY, initial_timestamp=10 * minute))
    stale = MavCodec(1, 1, Signing(KEY, initial_timestamp=9 * minute - 1)).encode(heartbeat())
    fresh = MavCodec(1, 1, Signing(KEY, initial_timestamp=9 * minute + 1)).encode(heartbeat())
    assert [e.kind for e in receiver.decode(stale).errors] == [DecodeErrorKind.REPLAY]
    assert len(receiver.decode(fresh).messages) == 1


def test_a_forged_frame_from_the_future_does_not_lock_out_the_genuine_sender() -> None:
    """pymavlink alone records a stream's timestamp before checking the signature: one
    frame with the genuine sender's ids, a wrong key and a far-future timestamp would
    make every genuine frame after it an old timestamp."""
    genuine = MavCodec(1, 1, Signing(KEY, link_id=0, initial_timestamp=10_000))
    forger = MavCodec(1, 1, Signing(OTHER_KEY, link_id=0, initial_timestamp=10**12))
    receiver = MavCodec(2, 1, Signing(KEY, initial_timestamp=10_000))
    assert len(receiver.decode(genuine.encode(heartbeat())).messages) == 1
    assert [e.kind for e in receiver.decode(forger.encode(heartbeat())).errors] == [
        DecodeErrorKind.BAD_SIGNATURE
    ]
    assert len(receiver.decode(genuine.encode(heartbeat())).messages) == 1


def test_a_corrupted_signed_frame_is_a_bad_crc_and_a_datagram_is_filed_frame_by_frame() -> None:
    sender = MavCodec(1, 1, Signing(KEY, initial_timestamp=10_000))
    receiver = MavCodec(2, 1, Signing(KEY, initial_timestamp=10_000))
    good = sender.encode(heartbeat())
    bad = bytearray(sender.encode(heartbeat()))
    bad[12] ^= 0xFF  # a payload byte
    unsigned = MavCodec(1, 1).encode(heartbeat())
    decoded = receiver.decode(good + bytes(bad) + unsigned + sender.encode(heartbeat()))
    assert len(decoded.messages) == 2
    assert sorted(e.kind.value for e in decoded.errors) == ["bad_crc", "unsigned"]


def test_signing_timestamps_follow_the_callers_clock_and_never_go_back() -> None:
    codec = MavCodec(1, 1, Signing(KEY, initial_timestamp=500))
    codec.advance_signing_timestamp(10_000)
    frame = codec.encode(heartbeat())
    assert int.from_bytes(frame[-12:-6], "little") == 10_000
    codec.advance_signing_timestamp(20)  # never back
    assert int.from_bytes(codec.encode(heartbeat())[-12:-6], "little") == 10_001
    assert MavCodec(1, 1).signing_timestamp is None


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


def test_a_forgery_behind_resynchronising_bytes_does_not_lock_out_the_genuine_sender() -> None:
    """The review's poison: a frame with unknown incompat flags, or a MAVLink 1 header,
    in front of a wrong-key frame from the future with the genuine sender's ids. Every
    byte is filed here; none reaches a parser that keeps stream state."""
    genuine = MavCodec(1, 1, Signing(KEY, initial_timestamp=10_000))
    forger = MavCodec(1, 1, Signing(OTHER_KEY, initial_timestamp=10**12))
    receiver = MavCodec(2, 1, Signing(KEY, initial_timestamp=10_000))
    bad_flags = bytearray(MavCodec(1, 1).encode(heartbeat()))
    bad_flags[2] = 0x02
    v1_header = bytes((0xFE, 9, 0, 1, 1, 0))  # a MAVLink 1 header cut short
    for lead in (bytes(bad_flags), v1_header, b"\x00garbage"):
        datagram = lead + forger.encode(heartbeat())
        decoded = receiver.decode(datagram)
        assert decoded.messages == []
        assert DecodeErrorKind.BAD_SIGNATURE in [e.kind for e in decoded.errors] or (
            lead is v1_header
        ), decoded.errors
        assert len(receiver.decode(genuine.encode(heartbeat())).messages) == 1, lead


def test_a_validly_signed_frame_of_another_channel_or_of_this_endpoint_is_a_replay() -> None:
    companion_link = Signing(KEY, link_id=0, initial_timestamp=10_000, peer_link_id=0)
    receiver = MavCodec(3, 1, companion_link)  # the plant's end of UAV 3's companion link
    gcs_channel = MavCodec(3, 191, Signing(KEY, link_id=2, initial_timestamp=10_000))
    reflected = MavCodec(3, 1, Signing(KEY, link_id=0, initial_timestamp=10_000))
    companion = MavCodec(3, 191, Signing(KEY, link_id=0, initial_timestamp=10_000))
    for frame in (gcs_channel.encode(heartbeat()), reflected.encode(heartbeat())):
        assert [e.kind for e in receiver.decode(frame).errors] == [DecodeErrorKind.REPLAY]
    assert len(receiver.decode(companion.encode(heartbeat())).messages) == 1
    ground = MavCodec(0, 0, Signing(KEY, link_id=2, refused_systems=frozenset({3})))
    assert [e.kind for e in ground.decode(companion.encode(heartbeat())).errors] == [
        DecodeErrorKind.REPLAY
    ]


def test_a_forgotten_stream_starts_again_and_the_key_is_never_printed() -> None:
    receiver = MavCodec(2, 1, Signing(KEY, initial_timestamp=50_000))
    late = MavCodec(1, 1, Signing(KEY, initial_timestamp=40_000))
    assert len(receiver.decode(late.encode(heartbeat())).messages) == 1
    restarted = MavCodec(1, 1, Signing(KEY, initial_timestamp=20_000))  # its clock is behind
    assert [e.kind for e in receiver.decode(restarted.encode(heartbeat())).errors] == [
        DecodeErrorKind.REPLAY
    ]
    receiver.forget_stream(0, 1, 1)  # supervision: the sender died
    assert len(receiver.decode(restarted.encode(heartbeat())).messages) == 1
    assert KEY.hex() not in repr(Signing(KEY)) and repr(KEY) not in repr(Signing(KEY))
