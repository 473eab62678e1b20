"""The stream splitter: whole MAVLink frames out of TCP bytes cut anywhere, garbage counted."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v10 import common as mavlink1

from mavlink_dialect.codec import DecodeErrorKind, MavCodec, Signing
from mavlink_dialect.framing import layout_of
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.stream import FrameSplitter


def frames(count: int, sysid: int = 1) -> list[bytes]:
    """Frames of several lengths, as an autopilot's step of telemetry has."""
    codec = MavCodec(sysid, 1)
    out = []
    for k in range(count):
        if k % 3 == 0:
            msg = mavlink.MAVLink_heartbeat_message(1, 12, 0, 0, 0, 3)
        elif k % 3 == 1:
            msg = mavlink.MAVLink_local_position_ned_message(10 * k, 1.0, -2.0, -3.5, 1, 0, 0)
        else:
            msg = mavlink.MAVLink_statustext_message(6, b"x" * (k % 40 + 1))
        out.append(codec.encode(msg))
    return out


def test_whole_frames_of_one_read_come_out_as_one_chunk() -> None:
    sent = frames(5)
    splitter = FrameSplitter()
    chunk = splitter.feed(b"".join(sent))
    assert chunk == b"".join(sent)
    assert splitter.frames == 5
    assert splitter.pending_bytes == 0
    decoded = MavCodec(255, 190).decode(chunk)
    assert decoded.errors == []
    assert [m.get_seq() for m in decoded.messages] == [0, 1, 2, 3, 4]


def test_a_frame_split_across_reads_is_kept_until_complete() -> None:
    first, second = frames(2)
    splitter = FrameSplitter()
    assert splitter.feed(first[:7]) == b""
    assert splitter.pending_bytes == 7
    assert splitter.feed(first[7:] + second[:3]) == first
    assert splitter.pending_bytes == 3
    assert splitter.feed(second[3:]) == second
    assert splitter.discarded_bytes == 0


def test_byte_by_byte_every_frame_comes_out_at_its_last_byte() -> None:
    sent = frames(6)
    splitter = FrameSplitter()
    chunks = [c for c in (splitter.feed(bytes([b])) for b in b"".join(sent)) if c]
    assert chunks == sent


def test_garbage_is_counted_and_dropped_and_the_frames_around_it_survive() -> None:
    a, b, c = frames(3)
    splitter = FrameSplitter()
    chunk = splitter.feed(b"hello" + a + b"\x00\x01\x02" + b + c + b"tail")
    assert chunk == a + b + c
    assert splitter.discarded_bytes == 5 + 3 + 4
    assert splitter.discards == 3


def test_a_false_marker_in_garbage_gives_up_one_byte_and_the_frame_inside_it_is_found() -> None:
    (real,) = frames(1)
    # 0xFD, no flags, length 20: it "swallows" the real frame's first bytes; its CRC fails.
    fake = bytes([0xFD, 20, 0, 0, 0, 1, 1]) + (0).to_bytes(3, "little")
    splitter = FrameSplitter()
    assert layout_of(0) is not None  # HEARTBEAT: a known message, so its CRC is checked
    assert splitter.feed(fake + real + frames(1)[0]) == real + frames(1)[0]
    assert splitter.bad_crc_frames == 1
    assert splitter.discarded_bytes == len(fake)


def test_a_marker_with_unknown_incompat_flags_is_dropped_at_once() -> None:
    (real,) = frames(1)
    splitter = FrameSplitter()
    # Not held for its announced 255 bytes: its header says it cannot be a frame.
    assert splitter.feed(bytes([0xFD, 255, 0x80, 0, 0, 0, 0, 0, 0, 0]) + real) == real
    assert splitter.discarded_bytes == 10


def test_a_corrupted_frame_of_a_known_message_is_dropped() -> None:
    a, b = frames(2)
    corrupted = bytearray(a)
    corrupted[12] ^= 0xFF
    splitter = FrameSplitter()
    assert splitter.feed(bytes(corrupted) + b) == b
    assert splitter.bad_crc_frames == 1
    assert splitter.discarded_bytes == len(a)


def test_mavlink1_frames_are_cut_by_their_own_header() -> None:
    v1 = mavlink1.MAVLink(None, 1, 1)
    frame = mavlink1.MAVLink_heartbeat_message(1, 3, 0, 0, 0, 3).pack(v1)
    assert frame[0] == 0xFE
    assert len(frame) == 6 + 9 + 2
    (after,) = frames(1)
    splitter = FrameSplitter()
    assert splitter.feed(frame[:4]) == b""
    assert splitter.feed(frame[4:] + after) == frame + after
    # The codec, not the splitter, refuses MAVLink 1.
    errors = MavCodec(255, 190).decode(frame).errors
    assert [e.kind for e in errors] == [DecodeErrorKind.MAVLINK1]


def test_a_signed_frame_carries_its_13_byte_signature() -> None:
    signed = MavCodec(1, 1, Signing(bytes(range(32)), initial_timestamp=1))
    frame = signed.encode(mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 0, 3))
    assert frame[2] & 0x01
    assert len(frame) == 10 + frame[1] + 2 + 13
    (after,) = frames(1)
    splitter = FrameSplitter()
    assert splitter.feed(frame[:-5]) == b""  # the CRC is there, the signature is not
    assert splitter.feed(frame[-5:] + after) == frame + after
    assert splitter.discarded_bytes == 0


def test_another_dialects_message_is_cut_by_length_and_left_to_the_codec() -> None:
    assert layout_of(150) is None  # ardupilotmega's SENSOR_OFFSETS
    payload = bytes(range(42))
    foreign = bytes([0xFD, len(payload), 0, 0, 7, 1, 1, 150, 0, 0]) + payload + b"\x12\x34"
    (after,) = frames(1)
    splitter = FrameSplitter()
    assert splitter.feed(foreign + after) == foreign + after
    errors = MavCodec(255, 190).decode(foreign).errors
    assert [e.kind for e in errors] == [DecodeErrorKind.UNKNOWN_MESSAGE]


def test_garbage_without_a_marker_is_not_kept() -> None:
    splitter = FrameSplitter()
    assert splitter.feed(bytes(range(0x80)) * 100) == b""
    assert splitter.pending_bytes == 0
    assert splitter.discarded_bytes == 12800
    assert splitter.counters()["discards"] == 1


_NO_MARKER = st.binary(min_size=1, max_size=30).map(
    lambda b: bytes(x for x in b if x not in (0xFD, 0xFE)) or b"\x00"
)


@given(
    pieces=st.lists(st.one_of(st.integers(0, 5), _NO_MARKER), min_size=1, max_size=20),
    cuts=st.lists(st.integers(1, 64), min_size=1, max_size=30),
)
def test_any_cutting_of_frames_and_garbage_gives_the_frames_back_in_order(
    pieces: list[int | bytes], cuts: list[int]
) -> None:
    pool = frames(6)
    stream = b"".join(pool[p] if isinstance(p, int) else p for p in pieces)
    wanted = b"".join(pool[p] for p in pieces if isinstance(p, int))
    garbage = sum(len(p) for p in pieces if isinstance(p, bytes))
    splitter = FrameSplitter()
    out, at, k = b"", 0, 0
    while at < len(stream):
        size = cuts[k % len(cuts)]
        out += splitter.feed(stream[at : at + size])
        at, k = at + size, k + 1
    assert out == wanted
    assert splitter.discarded_bytes == garbage
    assert splitter.frames == sum(isinstance(p, int) for p in pieces)
    assert splitter.pending_bytes == 0
