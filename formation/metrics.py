"""Metrics of one run: formation errors, settling, input saturation, solve times.

Pure: it reads the files a run leaves (``truth.csv``, ``telemetry.tlog``,
``counters.json``, ``companion-<sysid>.json``) into arrays and computes plain
numbers from them; it runs nothing and reads no clock.

Definitions (paper Section 4, Fig. 9):

* The leader's error is its distance from the desired path ``p_d(t)`` at the
  row's time. A follower's error is its distance from the leader's *true*
  position plus the offsets along its reference chain: UAV 4 follows 3
  follows 1, so its target is ``p_1 + offset_3 + offset_4``. So a follower's
  error measures the formation's geometry, whatever its neighbour does.
* ``settling_time_s`` is the time of the first sample from which the error
  stays below the threshold to the end: 0.0 if it is below at every sample,
  None if the last sample is not below it (NaN is never below).
* ``rms_error_last_10s_m`` is over the samples with ``t >= t_end - 10 s``
  (all of them in a shorter run); ``t_end`` is the last time in the truth.
* A step is saturated when any axis of the applied input is within
  ``SATURATION_TOLERANCE_M_S2`` of its Eq. (2) bound.

The truth trace is cut at the last newline: after a crash its last line may
be a partial write, and a partial float would parse silently wrong. A tlog
may end inside a record for the same reason; the partial tail is ignored
and counted.
"""

from __future__ import annotations

import json
import math
import struct
from collections import Counter
from collections.abc import Collection, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from companion.core import desired_path
from formation.scenario import Scenario, companion_config
from mavlink_dialect.codec import MavCodec, MavMessage
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import COMPANION_COMPONENT_ID
from sitl_plant.core import TRUTH_COLUMNS
from sitl_plant.records import COUNTERS_FILE, TLOG_FILE, TRUTH_FILE

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Mode = Literal["lockstep", "realtime"]

METRICS_FILE = "metrics.json"
RMS_WINDOW_S = 10.0
"""The steady-state window at the end of a run."""
SATURATION_TOLERANCE_M_S2 = 1e-6
"""An input this close to its bound counts as saturated. A command the companion
saturated reaches the plant as float32 NED components and is turned back into
the velocity frame there, so it lands a few 1e-7 inside the bound, not on it."""
SIGNIFICANT_DIGITS = 6
_TIME_TOLERANCE_S = 1e-9
"""Step times are ``k * dt`` in floating point: a window edge must not drop a sample."""

_STAMP = struct.Struct(">Q")
_MAVLINK2_MARKER = 0xFD
_MAVLINK1_MARKER = 0xFE
_MAVLINK2_HEADER_CRC = 12
_MAVLINK1_HEADER_CRC = 8
_SIGNATURE_LEN = 13
_FORMATION_STATUS_ID = int(mavlink.MAVLINK_MSG_ID_FORMATION_STATUS)
_FORMATION_STATE_NAMES: dict[int, str] = {
    int(k): str(v.name).removeprefix("FORMATION_STATE_")
    for k, v in mavlink.enums["FORMATION_STATE"].items()
    if str(v.name) != "FORMATION_STATE_ENUM_END"
}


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
        )


class StatusLog(Mapping[int, StatusSeries]):
    """The FORMATION_STATUS series of a tlog by UAV sysid, with what reading it left out."""

    def __init__(
        self,
        series: Mapping[int, StatusSeries],
        frames: int = 0,
        truncated_tail_bytes: int = 0,
        unparsed_bytes: int = 0,
        decode_errors: int = 0,
    ) -> None:
        self._series = dict(series)
        self.frames = frames
        """Whole records in the tlog, of any message id."""
        self.truncated_tail_bytes = truncated_tail_bytes
        self.unparsed_bytes = unparsed_bytes
        self.decode_errors = decode_errors
        """FORMATION_STATUS frames the codec refused (bad CRC, malformed)."""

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
    the project's codec, by the sysid of the UAV that sent them."""
    split = split_tlog(data, {_FORMATION_STATUS_ID})
    codec = MavCodec(0, 0)
    by_sysid: dict[int, list[MavMessage]] = {}
    errors = 0
    for _stamp_us, frame in split.records:
        decoded = codec.decode(frame)
        errors += len(decoded.errors)
        for msg in decoded.messages:
            if msg.get_srcComponent() == COMPANION_COMPONENT_ID:
                by_sysid.setdefault(int(msg.get_srcSystem()), []).append(msg)
    series = {s: StatusSeries.from_messages(s, msgs) for s, msgs in sorted(by_sysid.items())}
    return StatusLog(series, split.frames, split.truncated_tail_bytes, split.unparsed_bytes, errors)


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


# -- errors -----------------------------------------------------------------------


@dataclass(frozen=True)
class ErrorSeries:
    """One UAV's formation error at its truth samples."""

    sysid: int
    t_s: FloatArray
    target_ned_m: FloatArray
    """(n, 3) where the UAV should be, NED m."""
    error_m: FloatArray
    """Distance from the target, m."""


def reference_chain(scenario: Scenario, sysid: int) -> tuple[int, ...]:
    """``(sysid, its reference, ..., the leader)``; the scenario has no cycles."""
    reference = {v.sysid: v.reference_sysid for v in scenario.vehicles}
    chain = [sysid]
    while (up := reference[chain[-1]]) is not None:
        chain.append(up)
    return tuple(chain)


def chain_offset_ned_m(scenario: Scenario, sysid: int) -> FloatArray:
    """Sum of the offsets along the chain: the target relative to the chain's leader."""
    offsets = {v.sysid: v.offset_ned_m for v in scenario.vehicles}
    chain = reference_chain(scenario, sysid)
    total = np.zeros(3)
    for member in chain[:-1]:
        total += np.asarray(offsets[member], dtype=np.float64)
    return total


def position_errors(scenario: Scenario, truth: Truth) -> dict[int, ErrorSeries]:
    """Each scenario UAV's error series (empty if it or its chain's leader has no truth)."""
    out = {}
    for v in scenario.vehicles:
        own = truth.vehicles.get(v.sysid)
        if own is None:
            out[v.sysid] = _empty_errors(v.sysid)
            continue
        if v.role == "leader":
            path = desired_path(companion_config(scenario, v.sysid, lockstep=True))
            assert path is not None  # the scenario refuses a leader without a path
            target = np.array([path.position_ned_m(t) for t in own.t_s.tolist()]).reshape(-1, 3)
            t_s, pos = own.t_s, own.pos_ned_m
        else:
            root = truth.vehicles.get(reference_chain(scenario, v.sysid)[-1])
            if root is None:
                out[v.sysid] = _empty_errors(v.sysid)
                continue
            # Rows of one step share t_s exactly (k * dt); a crash may leave a
            # last step with only some UAVs' rows.
            t_s, mine, theirs = np.intersect1d(own.t_s, root.t_s, return_indices=True)
            target = root.pos_ned_m[theirs] + chain_offset_ned_m(scenario, v.sysid)
            pos = own.pos_ned_m[mine]
        error = np.linalg.norm(pos - target, axis=1) if len(t_s) else np.zeros(0)
        out[v.sysid] = ErrorSeries(v.sysid, t_s, target, error)
    return out


def _empty_errors(sysid: int) -> ErrorSeries:
    return ErrorSeries(sysid, np.zeros(0), np.zeros((0, 3)), np.zeros(0))


def settling_time_s(t_s: FloatArray, error_m: FloatArray, threshold_m: float) -> float | None:
    """Time of the first sample from which ``error < threshold`` to the end.

    0.0 if every sample is below; None if the last one is not (or there are none).
    NaN counts as not below.
    """
    if len(error_m) == 0:
        return None
    above = np.flatnonzero(~(error_m < threshold_m))
    if len(above) == 0:
        return 0.0
    last = int(above[-1])
    if last == len(error_m) - 1:
        return None
    return float(t_s[last + 1])


def window_mask(
    t_s: FloatArray, t_end_s: float, window_s: float = RMS_WINDOW_S
) -> npt.NDArray[np.bool_]:
    """Samples with ``t >= t_end - window`` (all of them in a shorter run)."""
    mask: npt.NDArray[np.bool_] = t_s >= t_end_s - window_s - _TIME_TOLERANCE_S
    return mask


def rms(values: FloatArray) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else None


def saturated_fraction(accel_m_s2: FloatArray, a_max_m_s2: Sequence[float]) -> float | None:
    """Fraction of steps with any axis within ``SATURATION_TOLERANCE_M_S2`` of its bound."""
    if len(accel_m_s2) == 0:
        return None
    bound = np.asarray(a_max_m_s2, dtype=np.float64) - SATURATION_TOLERANCE_M_S2
    return float(np.mean(np.any(np.abs(accel_m_s2) >= bound, axis=1)))


def percentiles(values: npt.NDArray[Any]) -> dict[str, float | int | None]:
    """count, p50, p99 (linear interpolation) and max, as the companions report them."""
    if len(values) == 0:
        return {"count": 0, "p50": None, "p99": None, "max": None}
    p50, p99 = np.percentile(values, [50, 99])
    return {
        "count": len(values),
        "p50": _round(float(p50)),
        "p99": _round(float(p99)),
        "max": int(np.max(values))
        if np.issubdtype(values.dtype, np.integer)
        else _round(float(np.max(values))),
    }


# -- the metrics ------------------------------------------------------------------


def compute_metrics(
    scenario: Scenario,
    truth: Truth,
    statuses: Mapping[int, StatusSeries],
    counters: Mapping[str, Any],
    companion_stats: Mapping[int, Mapping[str, Any]],
    mode: Mode,
    wall_s: float | None = None,
) -> dict[str, Any]:
    """The run's metrics as plain JSON values (floats rounded, None for undefined).

    ``wall_s`` None takes the plant's ``runner.wall_s``. ``statuses`` read by
    ``read_statuses`` add the tlog's integrity counts under ``"tlog"``.
    """
    threshold = scenario.metrics.settle_threshold_m
    errors = position_errors(scenario, truth)
    t_end = truth.t_end_s
    runner = counters.get("runner") or {}
    if wall_s is None:
        wall_s = runner.get("wall_s")
    steps = truth.steps or int(counters.get("steps", 0))
    simulated_s = steps * scenario.dt_s
    vehicles = []
    follower_window: list[FloatArray] = []
    for index, v in enumerate(scenario.vehicles):
        series = errors[v.sysid]
        entry = _vehicle_metrics(
            scenario,
            index,
            series,
            truth.vehicles.get(v.sysid),
            statuses.get(v.sysid),
            counters,
            companion_stats.get(v.sysid),
            t_end,
        )
        vehicles.append(entry)
        if v.role == "follower" and t_end is not None:
            follower_window.append(series.error_m[window_mask(series.t_s, t_end)])
    if mode == "lockstep":
        late = (counters.get("plant") or {}).get("lockstep_missed_steps", 0)
    else:
        late = runner.get("late_steps", 0)
    settling = [entry["settling_time_s"] for entry in vehicles]
    pooled = np.concatenate(follower_window) if follower_window else np.zeros(0)
    out: dict[str, Any] = {
        "scenario": scenario.name,
        "mode": mode,
        "seed": scenario.seed,
        "dt_s": scenario.dt_s,
        "duration_s": scenario.duration_s,
        "steps": steps,
        "simulated_s": _round(simulated_s),
        "wall_s": _round(wall_s),
        "real_time_factor": _round(simulated_s / wall_s) if wall_s else None,
        "late_or_missed_steps": int(late),
        "settle_threshold_m": threshold,
        "vehicles": vehicles,
        "formation_rms_error_last_10s_m": _round(rms(pooled)),
        "all_settled": all(s is not None for s in settling),
        "formation_settling_time_s": (
            max(settling) if settling and all(s is not None for s in settling) else None
        ),
        "truth_truncated_rows": truth.truncated_rows,
    }
    if isinstance(statuses, StatusLog):
        out["tlog"] = statuses.integrity()
    return out


def _vehicle_metrics(
    scenario: Scenario,
    index: int,
    errors: ErrorSeries,
    truth: VehicleTruth | None,
    status: StatusSeries | None,
    counters: Mapping[str, Any],
    companion: Mapping[str, Any] | None,
    t_end_s: float | None,
) -> dict[str, Any]:
    v = scenario.vehicles[index]
    error, t_s = errors.error_m, errors.t_s
    n = len(error)
    settling = _round(settling_time_s(t_s, error, scenario.metrics.settle_threshold_m))
    window = error[window_mask(t_s, t_end_s)] if t_end_s is not None else error[:0]
    accel = truth.accel_m_s2 if truth is not None else np.zeros((0, 3))
    plant = (counters.get("vehicles") or {}).get(str(v.sysid)) or {}
    entry: dict[str, Any] = {
        "sysid": v.sysid,
        "role": v.role,
        "reference_sysid": v.reference_sysid,
        "reference_chain": list(reference_chain(scenario, v.sysid)),
        "samples": n,
        "final_error_m": _round(float(error[-1])) if n else None,
        "rms_error_last_10s_m": _round(rms(window)),
        "max_error_m": _round(float(np.max(error))) if n else None,
        "settling_time_s": settling,
        "settled": settling is not None,
        "max_abs_accel_m_s2": (
            [_round(float(a)) for a in np.max(np.abs(accel), axis=0)] if len(accel) else None
        ),
        "saturated_fraction": _round(saturated_fraction(accel, scenario.limits(index).a_max_m_s2)),
        "solve_time_us": percentiles(
            status.solve_time_us if status is not None else np.zeros(0, dtype=np.int64)
        ),
        "setpoints_received": plant.get("setpoints_accepted"),
        "setpoints_clipped": plant.get("setpoints_clipped"),
        "status_samples": status.samples if status is not None else 0,
        "status_states": _state_counts(status),
    }
    if companion is not None and "camera_to_setpoint_us" in companion:
        entry["camera_to_setpoint_us"] = companion["camera_to_setpoint_us"]
    return entry


def _state_counts(status: StatusSeries | None) -> dict[str, int]:
    if status is None:
        return {}
    counts = Counter(int(s) for s in status.state.tolist())
    return {_FORMATION_STATE_NAMES.get(k, str(k)): n for k, n in sorted(counts.items())}


def _round(value: float | None, digits: int = SIGNIFICANT_DIGITS) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return float(f"{value:.{digits}g}")


def run_metrics(
    run_dir: Path, scenario: Scenario, mode: Mode, wall_s: float | None = None
) -> dict[str, Any]:
    """Read every file of ``run_dir`` and compute its metrics."""
    return compute_metrics(
        scenario,
        read_truth(run_dir / TRUTH_FILE),
        read_statuses(run_dir / TLOG_FILE),
        read_counters(run_dir / COUNTERS_FILE),
        read_companion_stats(run_dir, (v.sysid for v in scenario.vehicles)),
        mode,
        wall_s,
    )


def write_metrics(run_dir: Path, metrics: Mapping[str, Any]) -> Path:
    """``metrics.json`` in ``run_dir``; refuses NaN (JSON has none)."""
    path = run_dir / METRICS_FILE
    path.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


# -- terminal summary -------------------------------------------------------------


def format_summary(metrics: Mapping[str, Any]) -> str:
    """A header line and one table row per UAV, for the terminal."""
    rtf = metrics.get("real_time_factor")
    header = (
        f"{metrics['scenario']}  mode={metrics['mode']}  steps={metrics['steps']}"
        f"  wall={_fmt(metrics.get('wall_s'), '.2f')} s"
        f"  real-time factor={_fmt(rtf, '.1f')}"
        f"  late/missed steps={metrics['late_or_missed_steps']}"
    )
    columns = (
        ("UAV", 4),
        ("role", 9),
        ("ref", 4),
        ("settle_s", 9),
        ("rms10_m", 9),
        ("max_m", 9),
        ("final_m", 9),
        ("sat_%", 6),
        ("solve_p99_us", 13),
    )
    lines = [header, " ".join(name.rjust(width) for name, width in columns)]
    for v in metrics["vehicles"]:
        saturated = v.get("saturated_fraction")
        settle = v.get("settling_time_s")
        cells = (
            str(v["sysid"]),
            str(v["role"]),
            "-" if v.get("reference_sysid") is None else str(v["reference_sysid"]),
            "never" if settle is None and v.get("samples") else _fmt(settle, ".2f"),
            _fmt(v.get("rms_error_last_10s_m"), ".4f"),
            _fmt(v.get("max_error_m"), ".3f"),
            _fmt(v.get("final_error_m"), ".4f"),
            _fmt(None if saturated is None else 100.0 * saturated, ".1f"),
            _fmt((v.get("solve_time_us") or {}).get("p99"), ".0f"),
        )
        lines.append(" ".join(c.rjust(w) for c, (_, w) in zip(cells, columns, strict=True)))
    lines.append(
        f"formation RMS error, last {RMS_WINDOW_S:g} s: "
        f"{_fmt(metrics.get('formation_rms_error_last_10s_m'), '.4f')} m"
        f" (settle threshold {metrics['settle_threshold_m']:g} m)"
    )
    return "\n".join(lines)


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)
