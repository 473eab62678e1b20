"""MAVLink 2 frames made and read from the generated classes' own tables.

pymavlink frames in pure Python: it builds a header object, reads every field
through generated code and walks the received bytes with a per-frame state
machine -- about 2.5 us to pack and 7-12 us to parse one message. Here the
same work is one ``struct`` call per payload and per header and one
``fastcrc`` call per checksum (the CRC pymavlink itself uses), driven by a
``MessageLayout`` built once, at import, for every class in ``mavlink_map``
from the metadata mavgen wrote into it (``unpacker``, ``orders``,
``lengths``, ``array_lengths``, ``crc_extra``, ...), each when first used.

The per-field work is compiled into four straight-line functions per
message, written as mavgen writes ``pack`` and ``__init__``: payload from a
message object, payload from field values, the whole frame from field values,
and the message object from a frame (CRC check, header and fields in one
function: each layer of calls cost ~0.1 us a frame, on ~57 frames a step of
case 1). It keeps the generated code's exact semantics (``o.field[i]`` for
array elements, ``_<name>_raw`` for ``char`` fields) and, measured, saves up
to ~1 us per message over a table-driven version (``itemgetter``/``attrgetter``
and ``__init__``). Compiling all 212 messages costs ~50-80 ms, so each is
compiled on first use.

The results are byte for byte what ``message.pack(mav)`` gives and objects
equal to what ``MAVLink.decode`` returns: instances of the generated class
with the same attributes, set in the same order (classes with a ``char``
field are still made by their ``__init__``, which turns the bytes into
``str``). There is no state here: sequence numbers, error counting and the
choice between this and pymavlink's own code are the codec's (``codec.py``).
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from fastcrc.crc16 import mcrf4xx

from mavlink_dialect.generated import formation as mavlink

MAVLINK2_MARKER = 0xFD
MAVLINK1_MARKER = 0xFE
HEADER_LEN = 10
"""MAVLink 2 header: marker, length, two flag bytes, seq, sysid, compid, 3-byte id."""
CHECKSUM_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01

_HEADER_AFTER_MARKER = struct.Struct("<BBBBBB")
"""Length to component id; the 3-byte message id follows, precomputed per layout."""
_MARKER_BYTE = bytes((MAVLINK2_MARKER,))
_CRC = struct.Struct("<H")


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """How one generated message class maps to and from its wire bytes.

    "Declared order" is the order of the class's ``__init__`` parameters
    (``fieldnames``, extension fields last); "wire order" is MAVLink 2's
    (``ordered_fieldnames``, sorted by type size), the order of ``payload``.
    """

    cls: type[Any]
    msg_id: int
    name: str
    payload: struct.Struct
    """The class's own ``unpacker``: the whole payload in wire order."""
    id_bytes: bytes
    crc_extra: bytes
    payload_of: Callable[[Any], bytes]
    """Message object -> untrimmed payload, reading it as the generated ``pack`` does."""
    payload_from: Callable[..., bytes]
    """Field values in declared order -> the same payload; extension fields optional."""
    frame_fields: Callable[..., bytes]
    """(seq, system id, component id, field values in declared order) -> the frame:
    ``frame(payload_from(*values), seq, system_id, component_id)[0]`` in one call."""
    read: Callable[[bytes, int, int], Any]
    """(data, start, end) -> the message object of the unsigned frame ``data[start:end]``;
    None if its CRC is bad. As ``MAVLink.decode``: a payload shorter than the struct is
    padded with zeros (MAVLink 2 trims them), a longer one is cut."""

    def frame(
        self, payload: bytes, seq: int, system_id: int, component_id: int
    ) -> tuple[bytes, bytes, int]:
        """One unsigned MAVLink 2 frame; returns it, its trimmed payload and its CRC.

        Exactly ``MAVLink_message._pack``: the payload loses its trailing
        zero bytes but keeps at least one, and the CRC covers the header
        after the marker, the payload and ``crc_extra``.
        """
        body = payload.rstrip(b"\x00") or payload[:1]
        after_marker = (
            _HEADER_AFTER_MARKER.pack(len(body), 0, 0, seq, system_id, component_id)
            + self.id_bytes
            + body
        )
        crc: int = mcrf4xx(self.crc_extra, mcrf4xx(after_marker))
        return _MARKER_BYTE + after_marker + _CRC.pack(crc), body, crc

    def checksum(self, data: bytes, start: int, end: int) -> int:
        """The CRC the unsigned frame ``data[start:end]`` should carry."""
        crc: int = mcrf4xx(self.crc_extra, mcrf4xx(data[start + 1 : end - CHECKSUM_LEN]))
        return crc


def carried_checksum(data: bytes, end: int) -> int:
    """The CRC carried by the frame that ends at ``end``."""
    return data[end - 2] | data[end - 1] << 8


def message_id(data: bytes, start: int) -> int:
    """The message id in the MAVLink 2 header at ``start``."""
    return data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16


def payload_offset(cls: type[Any], field: str) -> int:
    """Where a field of a generated message class starts in its payload (wire order).

    A MAVLink 2 payload loses its trailing zero bytes: a field at or past the
    received length is zero."""
    offset = 0
    items = iter(_struct_items(cls.unpacker.format))
    for name, count in zip(cls.ordered_fieldnames, cls.lengths, strict=True):
        if name == field:
            return offset
        offset += sum(next(items) for _ in range(count))
    raise KeyError(f"{cls.msgname} has no field {field}")


def _struct_items(fmt: str) -> list[int]:
    """The size of each item a ``struct`` format unpacks to (``10s`` is one)."""
    sizes = []
    for count, code in re.findall(r"(\d*)([a-zA-Z?])", fmt):
        if code in "sp":
            sizes.append(int(count or 1))
        else:
            sizes += [struct.calcsize("<" + code)] * int(count or 1)
    return sizes


def _source(cls: type[Any]) -> str:
    """The per-message functions, written as mavgen writes ``pack`` and ``__init__``."""
    declared: list[str] = list(cls.fieldnames)
    wire: list[str] = list(cls.ordered_fieldnames)
    types = dict(zip(declared, cls.fieldtypes, strict=True))
    # ``array_lengths`` and ``lengths`` (struct items per field) are in wire
    # order; see mavgen_python.generate.
    array_length = dict(zip(wire, cls.array_lengths, strict=True))
    items = dict(zip(wire, cls.lengths, strict=True))

    def pack_args(reader: str) -> str:
        """The ``pack`` arguments, reading fields as ``reader.field`` or as plain names."""
        args = []
        for name in wire:
            base = f"{reader}.{name}" if reader else name
            if types[name] == "char":
                args.append(f"{reader}._{name}_raw" if reader else name)
            elif array_length[name] == 0:
                args.append(base)
            else:
                args.extend(f"{base}[{i}]" for i in range(array_length[name]))
        return ", ".join(args)

    first_item: dict[str, int] = {}
    total = 0
    for name in wire:
        first_item[name] = total
        total += items[name]

    def value(name: str) -> str:
        first, count = first_item[name], items[name]
        if types[name] == "char":
            return f'u[{first}].rstrip(b"\\x00")'
        return f"u[{first}]" if count == 1 else f"list(u[{first}:{first + count}])"

    # Locals of the generated functions start with "_" (no MAVLink field does).
    lines = [
        "def payload_of(o):",
        f"    return _pack({pack_args('o')})",
        f"def payload_from({', '.join(declared)}):",
        f"    return _pack({pack_args('')})",
        # Named after the message: a wrong number of values raises a TypeError naming it.
        f"def {cls.msgname}(_seq, _system_id, _component_id, {', '.join(declared)}):",
        f"    _payload = _pack({pack_args('')})",
        "    _body = _payload.rstrip(b'\\x00') or _payload[:1]",
        "    _after = _head(_len(_body), 0, 0, _seq, _system_id, _component_id) + _id + _body",
        "    return _marker + _after + _crc_pack(_crc(_crc_extra, _crc(_after)))",
        "def read(data, start, end):",
        "    crc = data[end - 2] | data[end - 1] << 8",
        "    if crc != _crc(_crc_extra, _crc(data[start + 1 : end - 2])):",
        "        return None",
        "    length = data[start + 1]",
        "    if length >= _size:",
        "        u = _unpack_from(data, start + 10)",
        "    else:",
        "        u = _unpack(data[start + 10 : start + 10 + length] + bytes(_size - length))",
        # MAVLink_header.__init__'s attributes, in its order.
        "    header = _new(_Header)",
        "    header.mlen = length",
        "    header.seq = data[start + 4]",
        "    header.srcSystem = data[start + 5]",
        "    header.srcComponent = data[start + 6]",
        "    header.msgId = _msg_id",
        "    header.incompat_flags = 0",
        "    header.compat_flags = data[start + 3]",
        "    msgbuf = bytearray(data[start:end])",
    ]
    # pymavlink's decode sets _payload from byte 6 of the frame, inside the
    # MAVLink 2 header; kept, since it is what its objects hold.
    frame_attributes = [
        "    o._msgbuf = msgbuf",
        "    o._payload = msgbuf[6:-2]",
        "    o._crc = crc",
        "    o._header = header",
    ]
    if any(types[name] == "char" for name in declared):
        lines.append(f"    o = _cls({', '.join(value(name) for name in declared)})")
        lines.extend(frame_attributes)
    else:
        # What MAVLink_message.__init__, the class's __init__ and
        # MAVLink.decode leave on the object, in the order they set it.
        lines += [
            "    o = _new(_cls)",
            "    o._header = header",
            "    o._payload = msgbuf[6:-2]",
            "    o._msgbuf = msgbuf",
            "    o._crc = crc",
            "    o._fieldnames = _fieldnames",
            "    o._type = _type",
            "    o._signed = False",
            "    o._link_id = None",
            "    o._instances = None",
            "    o._instance_field = _instance_field",
            "    o._instance_offset = _instance_offset",
        ]
        lines.extend(f"    o.{name} = {value(name)}" for name in declared)
    lines.append("    return o")
    return "\n".join(lines) + "\n"


def _layout(cls: type[Any]) -> MessageLayout:
    id_bytes = cls.id.to_bytes(3, "little")
    crc_extra = bytes((cls.crc_extra,))
    namespace: dict[str, Any] = {
        "_pack": cls.unpacker.pack,
        "_unpack": cls.unpacker.unpack,
        "_unpack_from": cls.unpacker.unpack_from,
        "_size": cls.unpacker.size,
        "_new": object.__new__,
        "_cls": cls,
        "_Header": mavlink.MAVLink_header,
        "_msg_id": cls.id,
        "_fieldnames": cls.fieldnames,
        "_type": cls.msgname,
        "_instance_field": cls.instance_field,
        "_instance_offset": cls.instance_offset,
        "_head": _HEADER_AFTER_MARKER.pack,
        "_len": len,  # a field may be called "len" (GPS_INJECT_DATA)
        "_id": id_bytes,
        "_marker": _MARKER_BYTE,
        "_crc": mcrf4xx,
        "_crc_extra": crc_extra,
        "_crc_pack": _CRC.pack,
    }
    exec(compile(_source(cls), f"<framing of {cls.msgname}>", "exec"), namespace)
    payload_from = namespace["payload_from"]
    payload_from.__defaults__ = cls.__init__.__defaults__
    frame_fields = namespace[cls.msgname]
    frame_fields.__defaults__ = cls.__init__.__defaults__
    return MessageLayout(
        cls=cls,
        msg_id=cls.id,
        name=cls.msgname,
        payload=cls.unpacker,
        id_bytes=id_bytes,
        crc_extra=crc_extra,
        payload_of=namespace["payload_of"],
        payload_from=payload_from,
        frame_fields=frame_fields,
        read=namespace["read"],
    )


LAYOUTS: dict[int, MessageLayout] = {}
"""The layouts built so far, by message id: look one up with ``LAYOUTS.get(msg_id) or
layout_of(msg_id)``. Each is built on first use -- compiling all 212 at import cost
every process ~60 ms, and a companion uses a dozen (issue 11)."""
LAYOUTS_BY_CLASS: dict[type[Any], MessageLayout] = {}
"""The same, by generated class: ``LAYOUTS_BY_CLASS.get(cls) or layout_of_class(cls)``."""


def layout_of(msg_id: int) -> MessageLayout | None:
    """The layout of a message of the dialect (built and kept on first use); None for an
    id the dialect does not have."""
    layout = LAYOUTS.get(msg_id)
    if layout is None:
        cls = mavlink.mavlink_map.get(msg_id)
        if cls is None:
            return None
        layout = LAYOUTS[msg_id] = LAYOUTS_BY_CLASS[cls] = _layout(cls)
    return layout


def layout_of_class(cls: type[Any]) -> MessageLayout | None:
    """The layout of a generated message class (None for a class of another dialect)."""
    layout = LAYOUTS_BY_CLASS.get(cls)
    if layout is None:
        msg_id = getattr(cls, "id", None)
        if not isinstance(msg_id, int) or mavlink.mavlink_map.get(msg_id) is not cls:
            return None
        layout = layout_of(msg_id)
    return layout
