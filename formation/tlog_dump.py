"""``formation tlog``: a run's MAVLink log as text, with the formation dialect.

pymavlink's ``mavlogdump.py`` reads the file but knows only the dialects it
ships, so it shows ``FORMATION_STATUS`` and ``CAMERA_RELATIVE_BEARING`` as
``UNKNOWN_45501`` and ``UNKNOWN_45500``. This prints every frame (or those of
the types asked for) as ``time type (system:component) {fields}``, the time
in seconds of simulation.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from formation.config_loading import ConfigError
from formation.run_records import split_tlog
from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink


def message_ids(types: list[str]) -> set[int]:
    by_name = {cls.msgname: msg_id for msg_id, cls in mavlink.mavlink_map.items()}
    unknown = [t for t in types if t not in by_name]
    if unknown:
        raise ConfigError(f"--types: no message {', '.join(unknown)} in the formation dialect")
    return {by_name[t] for t in types}


def dump_lines(path: Path, types: list[str] | None = None) -> Iterator[str]:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    split = split_tlog(data, message_ids(types) if types else None)
    codec = MavCodec(0, 0)
    for stamp_us, frame in split.records:
        for msg in codec.decode(frame).messages:
            fields = ", ".join(f"{name}: {getattr(msg, name)}" for name in msg.get_fieldnames())
            source = f"{msg.get_srcSystem()}:{msg.get_srcComponent()}"
            yield f"{stamp_us / 1e6:10.3f} {msg.get_type()} ({source}) {{{fields}}}"
    if split.truncated_tail_bytes or split.unparsed_bytes:
        yield f"# {split.truncated_tail_bytes + split.unparsed_bytes} bytes at the end not read"
