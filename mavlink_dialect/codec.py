"""MAVLink 2 codec without I/O: bytes in, messages out; messages in, bytes out.

One ``MavCodec`` stands for one MAVLink endpoint (a system id and a component
id) on one link. It keeps the outgoing sequence number, parses whole UDP
datagrams, and turns everything a peer can get wrong -- garbage, truncated
frames, bad CRCs, MAVLink 1 frames, messages of another dialect, missing or
wrong signatures -- into counted, typed ``DecodeError`` values. It never
raises on received bytes and never touches a socket or a clock: the signing
timestamp is given by the caller.

Frames are made and read by ``framing`` from the generated classes' tables,
about 3x faster than pymavlink's pure-Python framing (decode ~2.5 us instead
of 7-12 us per message), with the same bytes, the same message objects and
the same errors, in the same order, for every input. The datagram walk below
mirrors pymavlink's robust parser: a run of garbage is one BAD_PREFIX up to
the next 0xFD/0xFE, and a frame is cut by the length its header announces.
pymavlink's own code stays the reference and still does the unusual work:
signed links (both ways), ``MAV_IGNORE_CRC``, MAVLink 1 frames and signed
frames on an unsigned link. There its parser is used as a pure state machine
(``file=None``, robust parsing on) and reset after every datagram, because on
UDP a frame never spans two datagrams.

On a signed link this module checks every frame itself (``_decode_signed``)
and files each refusal by cause: ``UNSIGNED`` (not signed and not an allowed
message; a MAVLink 1 frame), ``BAD_SIGNATURE`` (signed with another key, or
altered), ``REPLAY`` (a valid signature whose timestamp is not above the last
accepted from its (link id, system, component) stream, or a new stream more than
a minute behind this endpoint's own timestamp, the MAVLink rule; or a frame
validly signed for another channel -- another link id -- or carrying this
endpoint's own ids, or a refused system's). Only admitted frames are decoded,
one at a time, by a pymavlink parser that holds no key. pymavlink's own check
is not used: it records a stream's timestamp *before* it checks the signature,
so one forged frame with a future timestamp -- alone, or behind bytes that make
its parser resynchronise -- would make every genuine frame of that stream an
"old timestamp" from then on; here a stream's timestamp moves only with frames
whose signature is valid, and the endpoint's own timestamp with them (as
pymavlink's does).
"""

from __future__ import annotations

import enum
import hashlib
import re
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from mavlink_dialect.framing import (
    CHECKSUM_LEN,
    HEADER_LEN,
    IFLAG_SIGNED,
    LAYOUTS,
    LAYOUTS_BY_CLASS,
    MAVLINK1_MARKER,
    MAVLINK2_MARKER,
    SIGNATURE_LEN,
    MessageLayout,
    carried_checksum,
    layout_of,
    layout_of_class,
)
from mavlink_dialect.generated import formation as mavlink

MavMessage = Any
"""A message object of the generated dialect module (``MAVLink_*_message``)."""

_INITIAL_EXPECTED_LENGTH = mavlink.HEADER_LEN_V1 + 2
_V1_OVERHEAD = mavlink.HEADER_LEN_V1 + CHECKSUM_LEN
_V2_OVERHEAD = HEADER_LEN + CHECKSUM_LEN
_NEXT_MARKER = re.compile(rb"[\xfd\xfe]")
"""Where pymavlink's robust parser ends a run of garbage."""
_NEW_STREAM_SLACK = 6000 * 1000
"""A new signing stream may be this far behind (10 us units: one minute), as pymavlink."""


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
    """Signing is on and the frame is signed with another key (or altered)."""
    UNSIGNED = "unsigned"
    """Signing is on and the frame is not signed (nor an allowed message)."""
    REPLAY = "replay"
    """Signing is on and the frame's signature is valid but its timestamp is not newer
    than the last one accepted from its stream (or a new stream is over a minute old)."""


@dataclass(frozen=True, slots=True)
class DecodeError:
    """One piece of bad input, with pymavlink's reason as detail."""

    kind: DecodeErrorKind
    detail: str


FrameFilter = Callable[[bytes, int, int, int], bool]
"""(datagram, frame start, frame end, message id) -> whether to skip the frame."""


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

    secret_key: bytes = field(repr=False)
    link_id: int = 0
    initial_timestamp: int = 0
    allow_unsigned_msg_ids: frozenset[int] = frozenset()
    """Message ids accepted without a valid signature (e.g. RADIO_STATUS)."""
    peer_link_id: int | None = None
    """Frames must carry this link id (the channel's: a validly signed frame captured on
    another channel is a replay here); None: any."""
    refused_systems: frozenset[int] = frozenset()
    """Frames from these system ids are refused as replays (on a ground-station channel,
    the vehicles': their frames never come in there)."""

    def __post_init__(self) -> None:
        if len(self.secret_key) != 32:
            raise ValueError("a MAVLink 2 signing key has 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError("signing link_id is a byte")


def _frame_error(
    data: bytes, start: int, end: int, msg_id: int, layout: MessageLayout | None
) -> DecodeError:
    """Why the unsigned frame ``data[start:end]`` gave no message: its id is not the
    dialect's, or (with a layout) its CRC is wrong; pymavlink's words."""
    if layout is None:
        return DecodeError(DecodeErrorKind.UNKNOWN_MESSAGE, f"UNKNOWN_{msg_id}")
    carried, expected = carried_checksum(data, end), layout.checksum(data, start, end)
    reason = f"invalid MAVLink CRC in msgID {msg_id} 0x{carried:04x} should be 0x{expected:04x}"
    return DecodeError(DecodeErrorKind.BAD_CRC, reason)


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
        self._signed_link = signing is not None
        if signing is not None:
            self._setup_signing(signing)
        self.error_counts: Counter[DecodeErrorKind] = Counter()
        self.messages_received = 0
        self.frames_lost = 0
        """Frames missing from the peers' sequence numbers (per source)."""
        self._last_seq: dict[tuple[int, int], int] = {}

    def _setup_signing(self, signing: Signing) -> None:
        self._signing = signing
        self._stream_timestamps: dict[tuple[int, int, int], int] = {}
        self._reader = mavlink.MAVLink(
            None, srcSystem=self.system_id, srcComponent=self.component_id
        )
        """Decodes the frames ``_decode_signed`` admitted: no key, so pymavlink checks no
        signature and keeps no stream state of its own (it would record a stream's
        timestamp before checking the signature)."""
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
    def signing_timestamp(self) -> int | None:
        """The timestamp the next signed frame will carry (None: an unsigned link)."""
        return int(self._mav.signing.timestamp) if self._signed_link else None

    def advance_signing_timestamp(self, timestamp: int) -> None:
        """Sign from at least ``timestamp`` on (10 us since 2015-01-01): the caller's
        clock. Never moves it back: each signed frame must be newer than the last."""
        if self._signed_link:
            state = self._mav.signing
            state.timestamp = max(int(state.timestamp), timestamp)

    @property
    def sequence(self) -> int:
        """Sequence number the next encoded frame will carry."""
        return int(self._mav.seq)

    # -- encoding ---------------------------------------------------------------

    def encode(self, message: MavMessage) -> bytes:
        """Pack ``message`` as one MAVLink 2 frame from this endpoint.

        Like ``message.pack``, this also leaves the frame's header, payload,
        bytes and CRC on the message (``get_msgbuf()`` and friends).
        """
        layout = LAYOUTS_BY_CLASS.get(type(message)) or layout_of_class(type(message))
        if layout is None or self._signed_link:
            return self._encode_with_pymavlink(message)
        mav = self._mav
        seq = mav.seq
        frame, body, crc = layout.frame(
            layout.payload_of(message), seq, mav.srcSystem, mav.srcComponent
        )
        mav.seq = (seq + 1) & 0xFF
        message._header = mavlink.MAVLink_header(
            layout.msg_id, 0, 0, len(body), seq, mav.srcSystem, mav.srcComponent
        )
        message._payload = body
        message._msgbuf = bytearray(frame)
        message._crc = crc
        return frame

    def encode_fields(self, msg_id: int, *values: Any) -> bytes:
        """The frame ``encode(cls(*values))`` gives, without making a message object.

        ``values`` are the message's fields in declared order -- the order
        of the generated ``MAVLink_<name>_message.__init__`` parameters --
        with the MAVLink 2 extension fields last and optional (missing ones
        take the constructor's defaults). Arrays are sequences (read as
        ``[0]``..``[n-1]``, as the generated ``pack`` does); ``char`` fields
        are ``bytes``, as the constructor takes them. A wrong number of
        values raises ``TypeError``; a value that does not fit its type
        raises ``struct.error``, as ``pack`` does.
        """
        layout = LAYOUTS.get(msg_id) or layout_of(msg_id)
        if layout is None:
            raise ValueError(f"message id {msg_id} is not in the formation dialect")
        if self._signed_link:
            return self._encode_with_pymavlink(layout.cls(*values))
        mav = self._mav
        seq = mav.seq
        frame = layout.frame_fields(seq, mav.srcSystem, mav.srcComponent, *values)
        mav.seq = (seq + 1) & 0xFF
        return frame

    def _encode_with_pymavlink(self, message: MavMessage) -> bytes:
        frame: bytes = message.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) & 0xFF
        return frame

    # -- decoding ---------------------------------------------------------------

    def decode(self, datagram: bytes) -> Decoded:
        """Parse one whole datagram into messages and errors."""
        return self.decode_skipping(datagram, None)[0]

    def decode_skipping(self, datagram: bytes, skip: FrameFilter | None) -> tuple[Decoded, int]:
        """``decode``, but a valid frame ``skip`` says yes to (it is given the datagram,
        the frame's start and end and its message id) is not made into a message: only
        counted, as a message received and in the sequence, and the returned count says
        how many. The caller that would have looked at those messages and dropped them
        saves their decoding (a companion: the camera's detections of other neighbours).
        ``skip`` sees every unsigned MAVLink 2 frame of a known message id before its
        CRC is checked; it must only read the bytes. Signed links skip nothing."""
        if self._signed_link:
            return self._decode_signed(datagram), 0
        if mavlink.MAVLINK_IGNORE_CRC:
            return self._decode_with_pymavlink(datagram), 0
        data = datagram if type(datagram) is bytes else bytes(datagram)
        messages: list[MavMessage] = []
        errors: list[DecodeError] = []
        skipped = 0
        layouts = LAYOUTS
        last_seq = self._last_seq
        size = len(data)
        start = 0
        while start < size:
            marker = data[start]
            if marker == MAVLINK2_MARKER and size - start >= 3 and not data[start + 2]:
                # An unsigned MAVLink 2 frame, filed as ``MAVLink.decode`` and ``_sort``
                # would (inline: the codec's hottest path).
                end = start + data[start + 1] + _V2_OVERHEAD
                if end > size:
                    break
                msg_id = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
                layout = layouts.get(msg_id) or layout_of(msg_id)
                if layout is None:
                    errors.append(_frame_error(data, start, end, msg_id, None))
                    start = end
                    continue
                if skip is None or not skip(data, start, end, msg_id):
                    msg = layout.read(data, start, end)
                    if msg is None:
                        errors.append(_frame_error(data, start, end, msg_id, layout))
                        start = end
                        continue
                    messages.append(msg)
                elif layout.checksum(data, start, end) == carried_checksum(data, end):
                    skipped += 1
                else:
                    errors.append(_frame_error(data, start, end, msg_id, layout))
                    start = end
                    continue
                source = (data[start + 5], data[start + 6])
                seq = data[start + 4]
                last = last_seq.get(source)
                if last is not None:
                    gap = (seq - last) & 0xFF
                    if gap:  # gap 0 is a duplicate, not a loss
                        self.frames_lost += gap - 1
                last_seq[source] = seq
                start = end
            elif marker == MAVLINK2_MARKER:
                if size - start < 3:
                    break
                flags = data[start + 2]
                end = start + data[start + 1] + _V2_OVERHEAD
                if flags & IFLAG_SIGNED:
                    end += SIGNATURE_LEN
                if end > size:
                    break
                if flags & ~IFLAG_SIGNED:
                    # pymavlink's parser reports the length it expects next (12).
                    errors.append(
                        DecodeError(
                            DecodeErrorKind.MALFORMED,
                            f"invalid incompat_flags 0x{flags:x} 0x{marker:x} {_V2_OVERHEAD}",
                        )
                    )
                else:
                    self._decode_frame_with_pymavlink(data[start:end], messages, errors)
                start = end
            elif marker == MAVLINK1_MARKER:
                if size - start < 3:
                    break
                end = start + data[start + 1] + _V1_OVERHEAD
                if end > size:
                    break
                self._decode_frame_with_pymavlink(data[start:end], messages, errors)
                start = end
            else:
                found = _NEXT_MARKER.search(data, start + 1)
                start = size if found is None else found.start()
                errors.append(DecodeError(DecodeErrorKind.BAD_PREFIX, "Bad prefix"))
        if start < size:
            # Reported first, where the pymavlink path puts it.
            errors.insert(0, DecodeError(DecodeErrorKind.TRUNCATED, f"{size - start} bytes left"))
        self.messages_received += len(messages) + skipped
        for error in errors:
            self.error_counts[error.kind] += 1
        return Decoded(messages, errors), skipped

    def _decode_frame_with_pymavlink(
        self, frame: bytes, messages: list[MavMessage], errors: list[DecodeError]
    ) -> None:
        try:
            msg = self._mav.decode(bytearray(frame))
        except mavlink.MAVError as reason:
            msg = mavlink.MAVLink_bad_data(bytearray(frame), reason.message)
        self._sort(msg, messages, errors)

    def forget_stream(self, link_id: int, system_id: int, component_id: int) -> None:
        """A peer is gone for good (its process died): its successor starts a new stream,
        whatever the timestamps of the dead one's last frames."""
        if self._signed_link:
            self._stream_timestamps.pop((link_id, system_id, component_id), None)

    def _decode_signed(self, datagram: bytes) -> Decoded:
        """A signed link's datagram, frame by frame: each one admitted (and decoded) or
        refused and filed by cause; nothing else of it is looked at."""
        data = datagram if type(datagram) is bytes else bytes(datagram)
        signing = self._signing
        allowed = signing.allow_unsigned_msg_ids
        key = signing.secret_key
        peer_link_id = signing.peer_link_id
        refused_systems = signing.refused_systems
        own = (self.system_id, self.component_id)
        state = self._mav.signing
        streams = self._stream_timestamps
        messages: list[MavMessage] = []
        errors: list[DecodeError] = []

        def refuse(kind: DecodeErrorKind, detail: str) -> None:
            errors.append(DecodeError(kind, detail))

        size = len(data)
        start = 0
        while start < size:
            marker = data[start]
            if marker == MAVLINK1_MARKER and size - start >= 3:
                end = start + data[start + 1] + _V1_OVERHEAD
                if end > size:
                    break
                refuse(DecodeErrorKind.UNSIGNED, "a MAVLink 1 frame (never signed)")
                start = end
                continue
            if marker != MAVLINK2_MARKER or size - start < 3:
                if marker in (MAVLINK1_MARKER, MAVLINK2_MARKER):
                    break  # a cut header: truncated
                found = _NEXT_MARKER.search(data, start + 1)
                start = size if found is None else found.start()
                refuse(DecodeErrorKind.BAD_PREFIX, "Bad prefix")
                continue
            flags = data[start + 2]
            signed = bool(flags & IFLAG_SIGNED)
            end = start + data[start + 1] + _V2_OVERHEAD + (SIGNATURE_LEN if signed else 0)
            if end > size:
                break
            msg_id = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
            frame_start, start = start, end
            if flags & ~IFLAG_SIGNED:
                refuse(DecodeErrorKind.MALFORMED, f"invalid incompat_flags 0x{flags:x}")
                continue
            if not signed:
                if msg_id in allowed:
                    self._read_admitted(data[frame_start:end], False, messages, errors)
                else:
                    refuse(DecodeErrorKind.UNSIGNED, f"unsigned msgID {msg_id}")
                continue
            layout = LAYOUTS.get(msg_id) or layout_of(msg_id)
            body_end = end - SIGNATURE_LEN
            if layout is None:
                refuse(DecodeErrorKind.UNKNOWN_MESSAGE, f"UNKNOWN_{msg_id}")
                continue
            if layout.checksum(data, frame_start, body_end) != carried_checksum(data, body_end):
                refuse(DecodeErrorKind.BAD_CRC, f"invalid MAVLink CRC in msgID {msg_id}")
                continue
            if (
                hashlib.sha256(key + data[frame_start : end - 6]).digest()[:6]
                != data[end - 6 : end]
            ):
                refuse(DecodeErrorKind.BAD_SIGNATURE, f"bad signature msgID {msg_id}")
                continue
            link_id, source = data[end - 13], (data[frame_start + 5], data[frame_start + 6])
            if (
                (peer_link_id is not None and link_id != peer_link_id)
                or source == own
                or source[0] in refused_systems
            ):
                # Validly signed, but not for this channel: captured elsewhere, or this
                # endpoint's own frame sent back.
                refuse(DecodeErrorKind.REPLAY, f"link {link_id} source {source} msgID {msg_id}")
                continue
            timestamp = int.from_bytes(data[end - 12 : end - 6], "little")
            stream = (link_id, *source)
            last = streams.get(stream)
            if (last is not None and timestamp <= last) or (
                last is None and timestamp + _NEW_STREAM_SLACK < int(state.timestamp)
            ):
                refuse(DecodeErrorKind.REPLAY, f"old timestamp {timestamp} msgID {msg_id}")
                continue
            streams[stream] = timestamp
            state.timestamp = max(int(state.timestamp), timestamp)
            self._read_admitted(data[frame_start:end], True, messages, errors)
        if start < size:
            errors.insert(0, DecodeError(DecodeErrorKind.TRUNCATED, f"{size - start} bytes left"))
        self.messages_received += len(messages)
        for error in errors:
            self.error_counts[error.kind] += 1
        return Decoded(messages, errors)

    def _read_admitted(
        self, frame: bytes, signed: bool, messages: list[MavMessage], errors: list[DecodeError]
    ) -> None:
        """Decode an admitted frame; ``signed``: its signature was checked here (the
        key-less reader cannot say so itself: ``get_signed()`` tells the plant that the
        frame speaks for the key's holder)."""
        try:
            msg = self._reader.decode(bytearray(frame))
        except mavlink.MAVError as reason:
            errors.append(DecodeError(DecodeErrorKind.MALFORMED, str(reason.message)))
            return
        msg._signed = signed
        self._sort(msg, messages, errors)

    def _decode_with_pymavlink(self, datagram: bytes) -> Decoded:
        """pymavlink's parser over the whole datagram: the reference, and MAV_IGNORE_CRC."""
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
            self._sort(msg, messages, errors)
        self.messages_received += len(messages)
        for error in errors:
            self.error_counts[error.kind] += 1
        return Decoded(messages, errors)

    def _sort(self, msg: MavMessage, messages: list[MavMessage], errors: list[DecodeError]) -> None:
        """File one object of pymavlink's parser as a message or an error."""
        msg_type = msg.get_type()
        if msg_type == "BAD_DATA":
            errors.append(DecodeError(_classify(str(msg.reason)), str(msg.reason)))
        elif msg_type.startswith("UNKNOWN_"):
            errors.append(DecodeError(DecodeErrorKind.UNKNOWN_MESSAGE, msg_type))
        elif msg.get_msgbuf()[0] != MAVLINK2_MARKER:
            errors.append(DecodeError(DecodeErrorKind.MAVLINK1, msg_type))
        else:
            self._track_sequence(msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq())
            messages.append(msg)

    def _track_sequence(self, system_id: int, component_id: int, seq: int) -> None:
        source = (system_id, component_id)
        last = self._last_seq.get(source)
        if last is not None:
            gap = (seq - last) & 0xFF
            if gap:  # gap 0 is a duplicate, not a loss
                self.frames_lost += gap - 1
        self._last_seq[source] = seq

    @property
    def errors_total(self) -> int:
        return sum(self.error_counts.values())
