"""Reading a run's files into arrays: ``truth.csv``, ``telemetry.tlog``,
``counters.json`` and the ``companion-<sysid>.json`` statistics.

It parses and counts what it could not parse; it computes no metric
(``formation.metrics`` does) and reads no clock.

The truth trace is cut at the last newline: after a crash its last line may
be a partial write, and a partial float would parse silently wrong. A tlog
may end inside a record for the same reason; the partial tail is ignored
and counted.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Collection, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mavlink_dialect.codec import MavCodec, MavMessage
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID, COMPANION_COMPONENT_ID
from sitl_plant.core import TRUTH_COLUMNS

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_STAMP = struct.Struct(">Q")
_MAVLINK2_MARKER = 0xFD
_MAVLINK1_MARKER = 0xFE
_MAVLINK2_HEADER_CRC = 12
_MAVLINK1_HEADER_CRC = 8
_SIGNATURE_LEN = 13
_FORMATION_STATUS_ID = int(mavlink.MAVLINK_MSG_ID_FORMATION_STATUS)
_PARAM_VALUE_ID = int(mavlink.MAVLINK_MSG_ID_PARAM_VALUE)
BOUND_PARAMETERS = ("FORM_AX_MAX", "FORM_AY_MAX", "FORM_AZ_MAX")
"""The autopilot parameters of the Eq. (2) bounds on (a_x, a_y, a_z)."""


def companion_stats_file(sysid: int) -> str:
    return f"companion-{sysid}.json"


# -- truth ------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleTruth:
    """One UAV's rows of the truth trace, as arrays of length n (one per step)."""

    sysid: int
    t_s: FloatArray
    """Step time, s."""
    pos_ned_m: FloatArray
    """(n, 3) true position, NED m."""
    v_m_s: FloatArray
    chi_rad: FloatArray
    gamma_rad: FloatArray
    accel_m_s2: FloatArray
    """(n, 3) paper-frame input (a_x, a_y, a_z) applied from t_s to t_s + dt, m/s^2."""
    mode: tuple[str, ...]
    armed: npt.NDArray[np.bool_]

    @property
    def samples(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class Truth:
    vehicles: dict[int, VehicleTruth]
    """By sysid, in the order of the trace."""
    truncated_rows: int = 0
    """Partial last lines dropped (a run that ended in a crash)."""

    @property
    def t_end_s(self) -> float | None:
        ends = [float(v.t_s[-1]) for v in self.vehicles.values() if v.samples]
        return max(ends) if ends else None

    @property
    def steps(self) -> int:
        return max((v.samples for v in self.vehicles.values()), default=0)


def truth_from_rows(rows: Iterable[Sequence[Any]], truncated_rows: int = 0) -> Truth:
    """Rows in ``TRUTH_COLUMNS`` order (``PlantCore.truth_rows`` or parsed CSV) as arrays."""
    grouped: dict[int, list[Sequence[Any]]] = {}
    for row in rows:
        if len(row) != len(TRUTH_COLUMNS):
            raise ValueError(f"truth row has {len(row)} fields, expected {len(TRUTH_COLUMNS)}")
        grouped.setdefault(int(row[1]), []).append(row)
    vehicles = {}
    for sysid, group in grouped.items():
        numbers = np.array([row[:11] for row in group], dtype=np.float64)
        vehicles[sysid] = VehicleTruth(
            sysid=sysid,
            t_s=numbers[:, 0].copy(),
            pos_ned_m=numbers[:, 2:5].copy(),
            v_m_s=numbers[:, 5].copy(),
            chi_rad=numbers[:, 6].copy(),
            gamma_rad=numbers[:, 7].copy(),
            accel_m_s2=numbers[:, 8:11].copy(),
            mode=tuple(str(row[11]) for row in group),
            armed=np.array([bool(int(row[12])) for row in group], dtype=np.bool_),
        )
    return Truth(vehicles, truncated_rows)


def read_truth(path: Path) -> Truth:
    """Parse ``truth.csv``; a malformed line raises ``ValueError`` naming it."""
    text = path.read_text(encoding="ascii")
    lines = text.split("\n")
    # A complete file ends with a newline, so the last piece is empty; anything
    # else is a line cut short by a crash.
    truncated = 1 if lines[-1] else 0
    lines = lines[:-1]
    if not lines:
        raise ValueError(f"{path}: no header")
    header = tuple(lines[0].split(","))
    if header != TRUTH_COLUMNS:
        raise ValueError(f"{path}: header {lines[0]!r} is not {','.join(TRUTH_COLUMNS)!r}")
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        fields = line.split(",")
        if len(fields) != len(TRUTH_COLUMNS):
            raise ValueError(f"{path}:{number}: {len(fields)} fields, expected 13")
        try:
            row = (*(float(f) for f in fields[:11]), fields[11], int(fields[12]))
        except ValueError as exc:
            raise ValueError(f"{path}:{number}: {exc}") from None
        rows.append(row)
    return truth_from_rows(rows, truncated)


# -- telemetry log ----------------------------------------------------------------


@dataclass(frozen=True)
class TlogSplit:
    """A tlog cut into (stamp, frame) records."""

    records: list[tuple[int, bytes]]
    """(simulation time in us, one MAVLink frame), the ids asked for only."""
    frames: int
    """Whole records in the file, of any message id."""
    truncated_tail_bytes: int
    """Bytes of a last record cut short (a crash mid-write); ignored."""
    unparsed_bytes: int
    """Bytes from a record that does not start a MAVLink frame to the end; ignored."""


def split_tlog(data: bytes, msgids: Collection[int] | None = None) -> TlogSplit:
    """Records of ``data`` (8-byte big-endian stamp, then one frame), kept if their
    message id is in ``msgids`` (all if None). The length of each frame comes from
    its header, so frames are not decoded here."""
    records: list[tuple[int, bytes]] = []
    frames = 0
    pos, end = 0, len(data)
    while pos < end:
        header = pos + _STAMP.size
        if header + 3 > end:
            return TlogSplit(records, frames, end - pos, 0)
        marker, length, flags = data[header], data[header + 1], data[header + 2]
        if marker == _MAVLINK2_MARKER:
            size = _MAVLINK2_HEADER_CRC + length + (_SIGNATURE_LEN if flags & 1 else 0)
        elif marker == _MAVLINK1_MARKER:
            size = _MAVLINK1_HEADER_CRC + length
        else:
            return TlogSplit(records, frames, 0, end - pos)
        if header + size > end:
            return TlogSplit(records, frames, end - pos, 0)
        frames += 1
        if msgids is None or _msgid(data, header, marker) in msgids:
            records.append((_STAMP.unpack_from(data, pos)[0], data[header : header + size]))
        pos = header + size
    return TlogSplit(records, frames, 0, 0)


def _msgid(data: bytes, header: int, marker: int) -> int:
    if marker == _MAVLINK2_MARKER:
        return int.from_bytes(data[header + 7 : header + 10], "little")
    return data[header + 5]


@dataclass(frozen=True)
class StatusSeries:
    """One companion's FORMATION_STATUS messages as arrays of length n."""

    sysid: int
    t_s: FloatArray
    """Control step time (the message's ``time_usec``), s."""
    state: IntArray
    """FORMATION_STATE values."""
    ref_pos_ned_m: FloatArray
    """(n, 3) estimated reference position, NED m (NaN before the reference is seen)."""
    u_ned_m_s: FloatArray
    """(n, 3) outer-loop virtual input u (Eq. 33), NED m/s."""
    s_v_m_s: FloatArray
    s_chi_rad: FloatArray
    s_gamma_rad: FloatArray
    accel_cmd_m_s2: FloatArray
    """(n, 3) commanded (a_x, a_y, a_z) after saturation, m/s^2."""
    solve_time_us: IntArray
    nis: FloatArray
    measurements_rejected: IntArray
    reference_sysid: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """The reference in use at each step (0: none, the leader)."""

    @property
    def samples(self) -> int:
        return len(self.t_s)

    @classmethod
    def from_messages(cls, sysid: int, messages: Sequence[MavMessage]) -> StatusSeries:
        def floats(name: str) -> FloatArray:
            return np.array([getattr(m, name) for m in messages], dtype=np.float64)

        def vectors(name: str) -> FloatArray:
            return np.array([getattr(m, name) for m in messages], dtype=np.float64).reshape(-1, 3)

        def ints(name: str) -> IntArray:
            return np.array([getattr(m, name) for m in messages], dtype=np.int64)

        return cls(
            sysid=sysid,
            t_s=ints("time_usec").astype(np.float64) / 1e6,
            state=ints("state"),
            ref_pos_ned_m=vectors("ref_pos_ned_m"),
            u_ned_m_s=vectors("u_ned_m_s"),
            s_v_m_s=floats("s_v_m_s"),
            s_chi_rad=floats("s_chi_rad"),
            s_gamma_rad=floats("s_gamma_rad"),
            accel_cmd_m_s2=vectors("accel_cmd_m_s2"),
            solve_time_us=ints("solve_time_us"),
            nis=floats("nis"),
            measurements_rejected=ints("measurements_rejected"),
            reference_sysid=ints("reference_sysid"),
        )


@dataclass(frozen=True)
class BoundValue:
    """A vehicle's PARAM_VALUE of one of its input bounds (``BOUND_PARAMETERS``): the
    bound in force from its tlog stamp on (a ground station's PARAM_SET, or a read)."""

    t_s: float
    """Simulation time of the PARAM_VALUE, s."""
    axis: int
    """0 for a_x, 1 for a_y, 2 for a_z."""
    a_max_m_s2: float


class StatusLog(Mapping[int, StatusSeries]):
    """The FORMATION_STATUS series of a tlog by UAV sysid, with what reading it left out,
    and the input bounds the vehicles announced (``bounds``)."""

    def __init__(
        self,
        series: Mapping[int, StatusSeries],
        frames: int = 0,
        truncated_tail_bytes: int = 0,
        unparsed_bytes: int = 0,
        decode_errors: int = 0,
        bounds: Mapping[int, Sequence[BoundValue]] | None = None,
    ) -> None:
        self._series = dict(series)
        self.frames = frames
        """Whole records in the tlog, of any message id."""
        self.truncated_tail_bytes = truncated_tail_bytes
        self.unparsed_bytes = unparsed_bytes
        self.decode_errors = decode_errors
        """FORMATION_STATUS and PARAM_VALUE frames the codec refused (bad CRC, malformed)."""
        self.bounds = {sysid: tuple(values) for sysid, values in (bounds or {}).items()}
        """By vehicle sysid, in tlog order: its autopilot's PARAM_VALUE of each bound."""

    def __getitem__(self, sysid: int) -> StatusSeries:
        return self._series[sysid]

    def __iter__(self) -> Iterator[int]:
        return iter(self._series)

    def __len__(self) -> int:
        return len(self._series)

    def integrity(self) -> dict[str, int]:
        return {
            "frames": self.frames,
            "truncated_tail_bytes": self.truncated_tail_bytes,
            "unparsed_bytes": self.unparsed_bytes,
            "status_decode_errors": self.decode_errors,
        }


def statuses_from_tlog(data: bytes) -> StatusLog:
    """The companions' FORMATION_STATUS (component 191) in tlog bytes, decoded with
    the project's codec, by the sysid of the UAV that sent them; and the
    autopilots' (component 1) PARAM_VALUE of the input bounds."""
    split = split_tlog(data, {_FORMATION_STATUS_ID, _PARAM_VALUE_ID})
    codec = MavCodec(0, 0)
    by_sysid: dict[int, list[MavMessage]] = {}
    bounds: dict[int, list[BoundValue]] = {}
    errors = 0
    for stamp_us, frame in split.records:
        decoded = codec.decode(frame)
        errors += len(decoded.errors)
        for msg in decoded.messages:
            sysid, component = int(msg.get_srcSystem()), msg.get_srcComponent()
            if msg.get_msgId() == _FORMATION_STATUS_ID and component == COMPANION_COMPONENT_ID:
                by_sysid.setdefault(sysid, []).append(msg)
            elif msg.get_msgId() == _PARAM_VALUE_ID and component == AUTOPILOT_COMPONENT_ID:
                name = str(msg.param_id)  # the codec strips the NUL padding
                if name in BOUND_PARAMETERS:
                    axis = BOUND_PARAMETERS.index(name)
                    value = BoundValue(stamp_us / 1e6, axis, float(msg.param_value))
                    bounds.setdefault(sysid, []).append(value)
    series = {s: StatusSeries.from_messages(s, msgs) for s, msgs in sorted(by_sysid.items())}
    return StatusLog(
        series, split.frames, split.truncated_tail_bytes, split.unparsed_bytes, errors, bounds
    )


def read_statuses(tlog_path: Path) -> StatusLog:
    """``statuses_from_tlog`` of a tlog file (a mapping sysid -> ``StatusSeries``);
    empty if the file does not exist (a run that never started its records)."""
    if not tlog_path.exists():
        return StatusLog({})
    return statuses_from_tlog(tlog_path.read_bytes())


# -- other run files --------------------------------------------------------------


def read_counters(path: Path) -> dict[str, Any]:
    """``counters.json``; an absent file (a plant that never closed) is empty."""
    if not path.exists():
        return {}
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return data


def read_companion_stats(run_dir: Path, sysids: Iterable[int]) -> dict[int, dict[str, Any]]:
    """The ``companion-<sysid>.json`` files that exist, by sysid."""
    out: dict[int, dict[str, Any]] = {}
    for sysid in sysids:
        path = run_dir / companion_stats_file(sysid)
        if path.exists():
            out[sysid] = json.loads(path.read_text(encoding="utf-8"))
    return out
