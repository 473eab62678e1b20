"""MAVLink 2 codec without I/O: bytes in, messages out; messages in, bytes out.

One ``MavCodec`` stands for one MAVLink endpoint (a system id and a component
id) on one link. It keeps the outgoing sequence number, parses whole UDP
datagrams, and turns everything a peer can get wrong -- garbage, truncated
frames, bad CRCs, MAVLink 1 frames, messages of another dialect, missing or
wrong signatures -- into counted, typed ``DecodeError`` values. It never
raises on received bytes and never touches a socket or a clock: the signing
timestamp is given by the caller.

The generated module's parser is used as a pure state machine (``file=None``,
robust parsing on) and reset after every datagram, because on UDP a frame
never spans two datagrams.
"""

from __future__ import annotations

import enum
from collections import Counter
from dataclasses import dataclass
from typing import Any, NamedTuple

from mavlink_dialect.generated import formation as mavlink

MavMessage = Any
"""A message object of the generated dialect module (``MAVLink_*_message``)."""

MAVLINK2_MARKER = 0xFD
_INITIAL_EXPECTED_LENGTH = mavlink.HEADER_LEN_V1 + 2


class DecodeErrorKind(enum.Enum):
    """What was wrong with received bytes."""

    BAD_PREFIX = "bad_prefix"
    """Bytes that do not start a MAVLink frame (garbage)."""
    TRUNCATED = "truncated"
    """The datagram ended inside a frame."""
    BAD_CRC = "bad_crc"
    """The frame's checksum does not match its content."""
    MALFORMED = "malformed"
    """Header, length or payload that cannot be decoded."""
    MAVLINK1 = "mavlink1"
    """A MAVLink 1 frame: this project speaks MAVLink 2 only."""
    UNKNOWN_MESSAGE = "unknown_message"
    """A message id the formation dialect does not define (another dialect)."""
    BAD_SIGNATURE = "bad_signature"
    """Signing is on and the frame is unsigned or signed with another key."""


@dataclass(frozen=True, slots=True)
class DecodeError:
    """One piece of bad input, with pymavlink's reason as detail."""

    kind: DecodeErrorKind
    detail: str


class Decoded(NamedTuple):
    """What one datagram held."""

    messages: list[MavMessage]
    errors: list[DecodeError]


@dataclass(frozen=True, slots=True)
class Signing:
    """MAVLink 2 message signing for one link.

    ``initial_timestamp`` is in the signing unit (10 us since
    2015-01-01 00:00:00 UTC); the runner derives it from its clock.
    """

    secret_key: bytes
    link_id: int = 0
    initial_timestamp: int = 0
    allow_unsigned_msg_ids: frozenset[int] = frozenset()
    """Message ids accepted without a valid signature (e.g. RADIO_STATUS)."""

    def __post_init__(self) -> None:
        if len(self.secret_key) != 32:
            raise ValueError("a MAVLink 2 signing key has 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError("signing link_id is a byte")


def _classify(reason: str) -> DecodeErrorKind:
    text = reason.lower()
    if "signature" in text:
        return DecodeErrorKind.BAD_SIGNATURE
    if "crc" in text:
        return DecodeErrorKind.BAD_CRC
    if "prefix" in text:
        return DecodeErrorKind.BAD_PREFIX
    return DecodeErrorKind.MALFORMED


class MavCodec:
    """Encoder and decoder for one MAVLink 2 endpoint (system, component)."""

    def __init__(self, system_id: int, component_id: int, signing: Signing | None = None) -> None:
        if not 0 <= system_id <= 255 or not 0 <= component_id <= 255:
            raise ValueError("MAVLink system and component ids are bytes")
        self.system_id = system_id
        self.component_id = component_id
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        if signing is not None:
            self._setup_signing(signing)
        self.error_counts: Counter[DecodeErrorKind] = Counter()
        self.messages_received = 0
        self.frames_lost = 0
        """Frames missing from the peers' sequence numbers (per source)."""
        self._last_seq: dict[tuple[int, int], int] = {}

    def _setup_signing(self, signing: Signing) -> None:
        state = self._mav.signing
        state.secret_key = signing.secret_key
        state.link_id = signing.link_id
        state.timestamp = signing.initial_timestamp
        state.sign_outgoing = True
        allowed = signing.allow_unsigned_msg_ids

        def allow_unsigned(_mav: Any, msg_id: int) -> bool:
            return msg_id in allowed

        state.allow_unsigned_callback = allow_unsigned

    @property
    def sequence(self) -> int:
        """Sequence number the next encoded frame will carry."""
        return int(self._mav.seq)

    def encode(self, message: MavMessage) -> bytes:
        """Pack ``message`` as one MAVLink 2 frame from this endpoint."""
        frame: bytes = message.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) & 0xFF
        return frame

    def decode(self, datagram: bytes) -> Decoded:
        """Parse one whole datagram into messages and errors."""
        mav = self._mav
        messages: list[MavMessage] = []
        errors: list[DecodeError] = []
        parsed = mav.parse_buffer(datagram)
        if mav.buf_len() > 0:
            errors.append(DecodeError(DecodeErrorKind.TRUNCATED, f"{mav.buf_len()} bytes left"))
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = _INITIAL_EXPECTED_LENGTH
        for msg in parsed or ():
            msg_type = msg.get_type()
            if msg_type == "BAD_DATA":
                errors.append(DecodeError(_classify(str(msg.reason)), str(msg.reason)))
            elif msg_type.startswith("UNKNOWN_"):
                errors.append(DecodeError(DecodeErrorKind.UNKNOWN_MESSAGE, msg_type))
            elif msg.get_msgbuf()[0] != MAVLINK2_MARKER:
                errors.append(DecodeError(DecodeErrorKind.MAVLINK1, msg_type))
            else:
                self._track_sequence(msg)
                messages.append(msg)
        self.messages_received += len(messages)
        for error in errors:
            self.error_counts[error.kind] += 1
        return Decoded(messages, errors)

    def _track_sequence(self, msg: MavMessage) -> None:
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = msg.get_seq()
        last = self._last_seq.get(source)
        if last is not None:
            gap = (seq - last) & 0xFF
            if gap:  # gap 0 is a duplicate, not a loss
                self.frames_lost += gap - 1
        self._last_seq[source] = seq

    @property
    def errors_total(self) -> int:
        return sum(self.error_counts.values())
