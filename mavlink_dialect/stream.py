"""Whole MAVLink frames out of a byte stream (TCP), without I/O.

On UDP a datagram carries whole frames; on TCP they arrive as bytes cut
anywhere. ``FrameSplitter.feed`` takes what one read gave and returns the
whole frames it completes as one chunk -- consecutive frames together, as one
datagram would carry them -- so that a codec or a core written for datagrams
takes it unchanged. A frame split across reads is kept until it is complete.

Frames are cut by the length their header announces: MAVLink 2 (0xFD) has a
10-byte header, the payload, a 2-byte CRC and, when its ``incompat_flags``
say it is signed, a 13-byte signature; MAVLink 1 (0xFE) a 6-byte header, the
payload and the CRC. After garbage the splitter resynchronises: bytes that
are no marker are discarded up to the next 0xFD/0xFE; a marker whose header
cannot be a frame (unknown ``incompat_flags``) or whose frame of a known
message fails its CRC gives up that one byte, since a real frame may start
inside it. A payload longer than the known message's is no sign of garbage
(a newer dialect may have added extension fields, which leave ``crc_extra``
as it is). Frames of message ids the formation dialect does not know
(another dialect's) are cut by length alone and left to the codec, which
counts them. Every discarded byte is counted, never raised on.

A false marker in garbage holds the frames behind it until its announced
length has arrived (at most 280 bytes) and its CRC has failed; on a healthy
stream that never happens.
"""

from __future__ import annotations

import re

from fastcrc.crc16 import mcrf4xx

from mavlink_dialect.framing import (
    CHECKSUM_LEN,
    HEADER_LEN,
    IFLAG_SIGNED,
    LAYOUTS,
    MAVLINK1_MARKER,
    MAVLINK2_MARKER,
    SIGNATURE_LEN,
    MessageLayout,
    layout_of,
)

HEADER_LEN_V1 = 6
"""MAVLink 1 header: marker, length, seq, sysid, compid, 1-byte id."""
_NEXT_MARKER = re.compile(rb"[\xfd\xfe]")


class FrameSplitter:
    """One stream's reassembly of whole MAVLink 1 and 2 frames, discards counted."""

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.frames = 0
        """Whole frames handed out."""
        self.discarded_bytes = 0
        """Bytes that started no frame (garbage, false markers, frames with a bad CRC)."""
        self.discards = 0
        """Runs of discarded bytes: each a resynchronisation."""
        self.bad_crc_frames = 0
        """Candidate frames of a known message whose CRC failed (their marker discarded)."""

    @property
    def pending_bytes(self) -> int:
        """Bytes kept for a frame not yet complete."""
        return len(self._buffer)

    def feed(self, data: bytes) -> bytes:
        """The whole frames completed by ``data``, back to back (empty if none)."""
        buf = self._buffer
        buf += data
        size = len(buf)
        out = bytearray()
        start = 0
        discarding = False
        while start < size:
            end = self._frame_end(buf, start, size)
            if end is None:
                break  # a frame (or what may be one) not complete yet
            if end > start:
                out += buf[start:end]
                self.frames += 1
                start = end
                discarding = False
                continue
            found = _NEXT_MARKER.search(buf, start + 1)
            skip_to = size if found is None else found.start()
            self.discarded_bytes += skip_to - start
            if not discarding:
                self.discards += 1
                discarding = True
            start = skip_to
        del buf[:start]
        return bytes(out)

    def _frame_end(self, buf: bytearray, start: int, size: int) -> int | None:
        """End of the frame at ``start``; ``start`` if none starts there; None if more
        bytes are needed to tell."""
        marker = buf[start]
        if marker == MAVLINK2_MARKER:
            if size - start < HEADER_LEN:
                return None
            flags = buf[start + 2]
            if flags & ~IFLAG_SIGNED:
                return start
            length = buf[start + 1]
            msg_id = buf[start + 7] | buf[start + 8] << 8 | buf[start + 9] << 16
            layout = LAYOUTS.get(msg_id) or layout_of(msg_id)
            end = start + HEADER_LEN + length + CHECKSUM_LEN
            if flags & IFLAG_SIGNED:
                end += SIGNATURE_LEN
            crc_end = end - SIGNATURE_LEN if flags & IFLAG_SIGNED else end
        elif marker == MAVLINK1_MARKER:
            if size - start < HEADER_LEN_V1:
                return None
            length = buf[start + 1]
            layout = LAYOUTS.get(buf[start + 5]) or layout_of(buf[start + 5])
            end = crc_end = start + HEADER_LEN_V1 + length + CHECKSUM_LEN
        else:
            return start
        if end > size:
            return None
        if layout is not None and not _crc_matches(layout, buf, start, crc_end):
            self.bad_crc_frames += 1
            return start
        return end

    def discard_pending(self) -> int:
        """Drop the bytes of an incomplete frame (its stream has ended); how many."""
        dropped = len(self._buffer)
        if dropped:
            self.discarded_bytes += dropped
            self.discards += 1
            self._buffer.clear()
        return dropped

    def counters(self) -> dict[str, int]:
        return {
            "frames": self.frames,
            "discarded_bytes": self.discarded_bytes,
            "discards": self.discards,
            "bad_crc_frames": self.bad_crc_frames,
        }


def _crc_matches(layout: MessageLayout, buf: bytearray, start: int, crc_end: int) -> bool:
    crc: int = mcrf4xx(layout.crc_extra, mcrf4xx(buf[start + 1 : crc_end - CHECKSUM_LEN]))
    return crc == buf[crc_end - 2] | buf[crc_end - 1] << 8
