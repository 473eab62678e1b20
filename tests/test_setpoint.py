"""The velocity-frame <-> NED acceleration mapping and setpoint decoding."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.setpoint import (
    TYPE_MASK_ACCEL_ONLY,
    AccelSetpoint,
    SetpointRefusal,
    accel_setpoint_message,
    body_to_ned,
    decode_accel_setpoint,
    ned_to_velocity_frame,
    velocity_frame_to_ned,
)

accel = st.floats(-50.0, 50.0)
chi = st.floats(-4 * math.pi, 4 * math.pi)
gamma = st.floats(-math.pi, math.pi)


@given(accel, accel, accel, chi, gamma)
def test_velocity_frame_round_trip_for_any_attitude(
    ax: float, ay: float, az: float, c: float, g: float
) -> None:
    cos_g = abs(math.cos(g))
    assume(cos_g > 1e-3)
    back = ned_to_velocity_frame(*velocity_frame_to_ned(ax, ay, az, c, g), c, g)
    # a_z is recovered through a division by cos(g).
    assert back == pytest.approx((ax, ay, az), abs=1e-9 / cos_g)


@given(accel, accel, accel, chi, gamma)
def test_ned_round_trip_for_any_attitude(
    an: float, ae: float, ad: float, c: float, g: float
) -> None:
    assume(abs(math.cos(g)) > 1e-3)
    back = velocity_frame_to_ned(*ned_to_velocity_frame(an, ae, ad, c, g), c, g)
    assert back == pytest.approx((an, ae, ad), abs=1e-9)


def ned_velocity(v: float, c: float, g: float) -> np.ndarray:
    return v * np.array([math.cos(g) * math.cos(c), math.cos(g) * math.sin(c), -math.sin(g)])


@given(
    st.floats(0.5, 30.0),
    accel,
    accel,
    accel,
    chi,
    st.floats(-1.4, 1.4),
)
def test_ned_vector_is_the_derivative_of_the_velocity_under_eq1(
    v: float, ax: float, ay: float, az: float, c: float, g: float
) -> None:
    # Eq. (1): vdot = a_x, chidot = a_z / v, gammadot = -a_y / v.
    h = 1e-6
    rates = np.array([ax, az / v, -ay / v])
    state = np.array([v, c, g])
    ahead, behind = state + h * rates, state - h * rates
    derivative = (ned_velocity(*ahead) - ned_velocity(*behind)) / (2 * h)
    assert velocity_frame_to_ned(ax, ay, az, c, g) == pytest.approx(derivative, abs=1e-4)


def test_closed_forms_flying_north_level() -> None:
    assert velocity_frame_to_ned(1.0, 0.0, 0.0, 0.0, 0.0) == pytest.approx((1, 0, 0))
    assert velocity_frame_to_ned(0.0, 0.0, 1.0, 0.0, 0.0) == pytest.approx((0, 1, 0))  # turns east
    assert velocity_frame_to_ned(0.0, 1.0, 0.0, 0.0, 0.0) == pytest.approx(
        (0, 0, 1)
    )  # pitches down


def test_closed_forms_flying_east_climbing_30_degrees() -> None:
    g = math.radians(30)
    n, e, d = velocity_frame_to_ned(2.0, 0.0, 0.0, math.pi / 2, g)
    assert (n, e, d) == pytest.approx((0.0, 2 * math.cos(g), -2 * math.sin(g)))
    # A turn command acts horizontally, scaled by cos(g).
    assert velocity_frame_to_ned(0.0, 0.0, 1.0, math.pi / 2, g) == pytest.approx(
        (-math.cos(g), 0.0, 0.0)
    )


def test_vertical_flight_drops_the_undefined_turn_component() -> None:
    assert ned_to_velocity_frame(0.0, 3.0, 0.0, 0.0, math.pi / 2)[2] == 0.0


@given(accel, accel, accel, chi, gamma)
def test_body_to_ned_is_a_rotation(f: float, r: float, d: float, c: float, g: float) -> None:
    out = body_to_ned(f, r, d, c, g)
    assert math.fsum(x * x for x in out) == pytest.approx(f * f + r * r + d * d, rel=1e-9, abs=1e-9)
    assert body_to_ned(1.0, 0.0, 0.0, c, g) == pytest.approx(
        tuple(ned_velocity(1.0, c, g)), abs=1e-12
    )


def wire(msg: object) -> object:
    """Send a message through the codec, as a vehicle would receive it."""
    return MavCodec(2, 1).decode(MavCodec(1, 191).encode(msg)).messages[0]


def test_setpoint_message_is_acceleration_only_local_ned() -> None:
    msg = wire(accel_setpoint_message(1234, 3, 1, (0.5, -1.0, 2.0)))
    assert msg.type_mask == TYPE_MASK_ACCEL_ONLY == 3135  # type: ignore[attr-defined]
    assert msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED  # type: ignore[attr-defined]
    decoded = decode_accel_setpoint(msg)
    assert decoded == AccelSetpoint(1234, mavlink.MAV_FRAME_LOCAL_NED, (0.5, -1.0, 2.0))


def raw_setpoint(type_mask: int, frame: int, afx: float = 0.0) -> object:
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, type_mask, 1, 2, 3, 4, 5, 6, afx, 0.0, 0.0, 0, 0
    )


@pytest.mark.parametrize(
    "type_mask",
    [0, 0b110111111000, TYPE_MASK_ACCEL_ONLY | 512, TYPE_MASK_ACCEL_ONLY & ~1024, 0xFFFF],
    ids=["everything", "position", "force", "yaw-used", "all-ignored"],
)
def test_other_type_masks_are_refused(type_mask: int) -> None:
    msg = raw_setpoint(type_mask, mavlink.MAV_FRAME_LOCAL_NED)
    assert decode_accel_setpoint(msg) is SetpointRefusal.UNSUPPORTED_MASK


@pytest.mark.parametrize(
    "frame",
    [mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD],
)
def test_other_frames_are_refused(frame: int) -> None:
    msg = raw_setpoint(TYPE_MASK_ACCEL_ONLY, frame)
    assert decode_accel_setpoint(msg) is SetpointRefusal.UNSUPPORTED_FRAME


def test_non_finite_accelerations_are_refused() -> None:
    msg = raw_setpoint(TYPE_MASK_ACCEL_ONLY, mavlink.MAV_FRAME_LOCAL_NED, afx=math.nan)
    assert decode_accel_setpoint(msg) is SetpointRefusal.NOT_FINITE


def test_body_ned_setpoints_rotate_with_the_attitude() -> None:
    setpoint = AccelSetpoint(0, mavlink.MAV_FRAME_BODY_NED, (1.0, 0.0, 0.0))
    assert setpoint.to_ned(math.pi / 2, 0.0) == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)
    local = AccelSetpoint(0, mavlink.MAV_FRAME_LOCAL_NED, (1.0, 0.0, 0.0))
    assert local.to_ned(math.pi / 2, 0.0) == (1.0, 0.0, 0.0)
