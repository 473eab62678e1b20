"""A companion reads only its reference's detections out of a camera datagram: the others
are told from two payload bytes and counted, not decoded (``other_neighbour_filter``).
Whatever the datagram -- detections of anyone by anyone, other messages, payloads trimmed
of their trailing zeros, corrupted or cut bytes -- the core must end up exactly where a
core that decodes every frame does."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import CompanionConfig
from companion.core import CompanionCore
from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink

SYSID = 2
REFERENCE = 1
LEADER_PATH = {
    "x_of_t": {"poly": (0.0, 1.0)},
    "y_of_x": {"poly": (0.0,)},
    "z_of_x": {"poly": (-10.0,)},
}


def config(leader: bool, lockstep: bool) -> CompanionConfig:
    data: dict[str, Any] = {"sysid": SYSID, "lockstep": lockstep}
    if leader:
        data.update(role="leader", path=LEADER_PATH)
    else:
        data.update(role="follower", reference_sysid=REFERENCE, offset_ned_m=(-2.0, 2.0, 0.0))
    return CompanionConfig.model_validate(data)


small_ids = st.sampled_from([0, 1, 2, 3, 255])
detections = st.builds(
    mavlink.MAVLink_camera_relative_bearing_message,
    st.sampled_from([0, 1, 10_000, 2**40]),
    st.integers(0, 2**32 - 1),
    small_ids,
    small_ids,
    st.sampled_from([0.0, 5.0, -1.0, float("nan")]),
    st.floats(-4.0, 4.0, width=32),
    st.floats(-2.0, 2.0, width=32),
    st.sampled_from([0.0, 0.05]),
    st.sampled_from([0.0, 0.005]),
    st.sampled_from([0, 1, 2, 3]),
)
others = st.sampled_from(
    [
        mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3),
        mavlink.MAVLink_attitude_message(10, 0.0, 0.1, 0.2, 0.0, 0.0, 0.0),
        mavlink.MAVLink_camera_relative_bearing_message(0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
    ]
)
frame = st.tuples(st.one_of(detections, others), small_ids, st.sampled_from([1, 100]))


def corrupt(data: bytes, draw: Any) -> bytes:
    how = draw(st.sampled_from(["none", "none", "flip", "cut", "garbage", "length"]))
    if not data or how == "none":
        return data
    if how == "flip":
        i = draw(st.integers(0, len(data) - 1))
        return data[:i] + bytes((data[i] ^ draw(st.integers(1, 255)),)) + data[i + 1 :]
    if how == "cut":
        return data[: draw(st.integers(0, len(data) - 1))]
    if how == "length":  # a header that announces another payload length
        return data[:1] + bytes((draw(st.integers(0, 255)),)) + data[2:]
    garbage: bytes = draw(st.binary(max_size=8))
    return garbage + data


@st.composite
def datagrams(draw: Any) -> list[bytes]:
    out = []
    for _ in range(draw(st.integers(1, 4))):
        frames = []
        for msg, sysid, compid in draw(st.lists(frame, max_size=6)):
            codec = MavCodec(sysid, compid)
            codec._mav.seq = draw(st.integers(0, 255))
            frames.append(corrupt(codec.encode(msg), draw))
        out.append(b"".join(frames))
    return out


def state(core: CompanionCore) -> tuple[object, ...]:
    camera = core.camera
    return (
        core.counters_dict(),
        camera.messages_received,
        camera.frames_lost,
        dict(camera.error_counts),
        [bytes(m.get_msgbuf()) for m, _ in core._pending],
        core.take_outgoing(),
    )


@settings(max_examples=300, deadline=None)
@given(
    leader=st.booleans(),
    lockstep=st.booleans(),
    received=datagrams(),
    now_s=st.floats(0.0, 10.0),
)
def test_skipping_other_neighbours_changes_nothing(
    leader: bool, lockstep: bool, received: list[bytes], now_s: float
) -> None:
    fast = CompanionCore(config(leader, lockstep))
    full = CompanionCore(config(leader, lockstep))
    full._camera_skip = None  # decodes every frame
    assert fast._camera_skip is not None
    for data in received:
        assert fast.receive_camera(data, now_s) == full.receive_camera(data, now_s)
        assert state(fast) == state(full)


def test_a_reference_detection_is_decoded_and_the_others_only_counted() -> None:
    core = CompanionCore(config(leader=False, lockstep=True))
    camera = MavCodec(SYSID, 100)
    frames = [
        camera.encode(
            mavlink.MAVLink_camera_relative_bearing_message(
                1000, 7, SYSID, detected, 5.0, 0.1, 0.0, 0.05, 0.005, 1
            )
        )
        for detected in (3, REFERENCE, 4)
    ]
    assert core.receive_camera(b"".join(frames), 0.0)
    assert [m.detected_sysid for m, _ in core._pending] == [REFERENCE]
    assert core.counters["camera_other_neighbours"] == 2
    assert core.camera.messages_received == 3
