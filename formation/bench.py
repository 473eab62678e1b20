"""``formation bench``: how fast formations fly here, as figures (never as a test).

For each scenario it flies the formation twice in lockstep -- as separate
processes over UDP (``formation run``'s machinery, without plots) and in one
process without sockets (``formation.inmemory``) -- and, optionally, in real
time. It prints, for each run:

* the flight's wall time (the plant's, first step to last), its steps per
  second and real-time factor, and the whole command's wall time and
  real-time factor (process starts, imports, the wait for the companions,
  shutdown and the metrics included; in one process: building the cores);
* the companions' latency from a reference camera packet's arrival to the
  departure of the setpoint computed with it -- arrival is the kernel's
  receive timestamp of the datagram, or the return of ``recvmsg`` where the
  platform has none, and a line below the table says which;
* the companion core's time per setpoint (its calls, without the sockets:
  the same code in a warm loop in one process and in a process that has just
  woken) and the solve time (estimator and controller);
* the worst companion's p50, p99 and max of each.

``--loopback`` adds what a loopback datagram between two processes costs
(``formation.loopback``).

``--uavs N`` adds a generated scenario of N UAVs (``generated_scenario``): a
grid behind a leader on case 1's path, cameras that see each UAV's few grid
neighbours, ports from 20000.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from companion.core import CompanionCore
from formation.config_loading import ConfigError, load_mapping, validate
from formation.inmemory import InMemoryFormation
from formation.scenario import Scenario, load_scenario_mapping
from formation.workers import PerProcess, per_process

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


ARRIVAL_STAMPS = {
    "kernel_receive": "the kernel's receive timestamp of the camera datagram "
    "(SO_TIMESTAMPNS, CLOCK_REALTIME)",
    "recv_return": "the return of recvmsg (no kernel receive timestamps on this platform)",
}
"""What ``camera_arrival_stamp`` in a companion's stats means."""


@dataclass(frozen=True)
class BenchResult:
    label: str
    uavs: int
    mode: str
    steps: int
    wall_s: float
    """The flight's: the plant's first step to its last."""
    command_wall_s: float
    """The whole command's, start-up and shutdown included."""
    latency_us: dict[str, float | None]
    core_us: dict[str, float | None]
    solve_us: dict[str, float | None]
    late_or_missed: int
    arrival_stamps: frozenset[str] = frozenset()
    """The companions' ``camera_arrival_stamp`` values (none in one process)."""
    companion_peak_mb: float | None = None
    """Processes: the largest companion's peak resident memory."""
    companion_ready_s: float | None = None
    """Processes: the slowest companion's start, process start to its first datagram."""
    plant_peak_mb: float | None = None
    """Processes: the plant's peak resident memory."""
    per_process: int = 1
    """Processes: companions hosted by each companion process (``--companions-per-process``)."""
    start_s: float | None = None
    """Processes: the plant's process start to its first step (it waits for every companion)."""

    @property
    def late_fraction(self) -> float:
        return self.late_or_missed / self.steps if self.steps else math.nan

    @property
    def how(self) -> str:
        """The mode, with the companions per process where a process hosts several."""
        return self.mode if self.per_process == 1 else f"{self.mode} x{self.per_process}"

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.wall_s if self.wall_s > 0 else math.nan

    @property
    def command_steps_per_s(self) -> float:
        return self.steps / self.command_wall_s if self.command_wall_s > 0 else math.nan


MAX_GENERATED_UAVS = 250
"""A MAVLink system id is one byte and the scenario keeps 251-255 for ground stations and
tools (``SystemId``): one formation holds at most 250 UAVs (so no grid of 256)."""


def generated_scenario(n: int, duration_s: float) -> dict[str, Any]:
    """N UAVs in a grid 2 m apart behind case 1's leader, each following its neighbour.

    Columns of ``ceil(sqrt(n))``: the front row is an echelon (each follows the
    one to its left, 2 m east of it), every other UAV follows the one ahead of
    it (2 m north of it). They start in their slots. Cameras see 2.5 m all
    around, so each UAV detects its two to four grid neighbours.
    """
    if not 1 <= n <= MAX_GENERATED_UAVS:
        raise ConfigError(
            f"--uavs {n}: a generated formation has 1..{MAX_GENERATED_UAVS} UAVs (a MAVLink "
            "system id is one byte; 251-255 are left to ground stations and tools)"
        )
    data = copy.deepcopy(load_mapping(CONFIGS / "case1.yaml"))
    columns = math.ceil(math.sqrt(n))
    origin = (2.0, -2.0, 0.0)
    vehicles: list[dict[str, Any]] = []
    for k in range(n):
        row, column = divmod(k, columns)
        pos = (origin[0] - 2.0 * row, origin[1] + 2.0 * column, origin[2])
        entry: dict[str, Any] = {
            "sysid": k + 1,
            "initial": {"pos_ned_m": pos, "chi_deg": 60.0},
        }
        if k == 0:
            entry["role"] = "leader"
        elif row == 0:
            entry.update(reference_sysid=k, offset_ned_m=(0.0, 2.0, 0.0))
        else:
            entry.update(reference_sysid=k + 1 - columns, offset_ned_m=(-2.0, 0.0, 0.0))
        vehicles.append(entry)
    data.update(
        name=f"grid{n}",
        duration_s=duration_s,
        vehicles=tuple(vehicles),
        camera={**dict(data.get("camera", {})), "range_max_m": 2.5},
        network={"link_base_port": 20000, "camera_base_port": 21000},
        lockstep={"startup_timeout_s": 30.0 + 2.0 * n},  # n companions start on 2 cores
    )
    return data


def _percentiles(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p99": None, "max": None}
    array = np.asarray(values, dtype=float)
    p50, p99 = np.percentile(array, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(array.max())}


def _pooled(run_dir: Path, key: str) -> dict[str, float | None]:
    """The worst companion's p50, p99 and max of ``key``."""
    worst: dict[str, float | None] = {"p50": None, "p99": None, "max": None}
    for path in sorted(run_dir.glob("companion-*.json")):
        stats = json.loads(path.read_text()).get(key) or {}
        for name, current in list(worst.items()):
            value = stats.get(name)
            if value is not None:
                worst[name] = value if current is None else max(current, value)
    return worst


def _process_worst(run_dir: Path, key: str) -> float | None:
    """The largest ``process.KEY`` over the companions' stats (None if none says)."""
    values = [
        value
        for path in sorted(run_dir.glob("companion-*.json"))
        if (value := (json.loads(path.read_text()).get("process") or {}).get(key)) is not None
    ]
    return max(values) if values else None


def _arrival_stamps(run_dir: Path) -> frozenset[str]:
    stamps = (
        json.loads(path.read_text()).get("camera_arrival_stamp")
        for path in run_dir.glob("companion-*.json")
    )
    return frozenset(s for s in stamps if s is not None)


def bench_processes(
    label: str,
    data: dict[str, Any],
    out: Path,
    lockstep: bool,
    companions_per_process: PerProcess = "auto",
) -> BenchResult:
    from formation.run import run_formation

    companions = sum(1 for v in data["vehicles"] if v.get("companion", True))
    size = per_process(companions_per_process, companions)
    suffix = "" if size == 1 else f"-x{size}"

    path = out / f"{label}.yaml"
    path.write_text(yaml.safe_dump(_plain(data), sort_keys=False))
    started = time.perf_counter()
    outcome = run_formation(
        path,
        lockstep=lockstep,
        out=out / f"{label}-{'lockstep' if lockstep else 'realtime'}{suffix}",
        plots=False,
        terminal=None,
        companions_per_process=size,
    )
    command_wall_s = time.perf_counter() - started
    counters = json.loads((outcome.run_dir / "counters.json").read_text())
    runner = counters["runner"]
    missed = (
        counters["plant"].get("lockstep_missed_steps", 0)
        if lockstep
        else runner.get("late_steps", 0)
    )
    return BenchResult(
        label,
        len(data["vehicles"]),
        "processes" if lockstep else "real time",
        int(counters["steps"]),
        float(runner["wall_s"]),
        command_wall_s,
        _pooled(outcome.run_dir, "camera_to_setpoint_us"),
        _pooled(outcome.run_dir, "core_time_us"),
        _pooled(outcome.run_dir, "solve_time_us"),
        int(missed),
        _arrival_stamps(outcome.run_dir),
        _mb(_process_worst(outcome.run_dir, "peak_resident_kb")),
        _process_worst(outcome.run_dir, "ready_s"),
        _mb(runner.get("peak_resident_kb")),
        size,
        runner.get("first_step_process_age_s"),
    )


def _mb(kb: float | None) -> float | None:
    return None if kb is None else kb / 1024.0


class CoreTimer:
    """Time inside one companion core's calls (camera and telemetry in, datagrams out),
    by wrapping them on the instance: what the companion runner times as ``core_time_us``."""

    def __init__(self, core: CompanionCore) -> None:
        self.ns = 0
        for name in ("receive_camera", "receive_link", "take_outgoing"):
            setattr(core, name, self._timed(getattr(core, name)))

    def _timed(self, call: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any) -> Any:
            started = time.perf_counter_ns()
            try:
                return call(*args)
            finally:
                self.ns += time.perf_counter_ns() - started

        return timed

    def take_us(self) -> float:
        """Microseconds since the last call, and start again."""
        us, self.ns = self.ns / 1000.0, 0
        return us


def bench_in_memory(label: str, data: dict[str, Any]) -> BenchResult:
    started = time.perf_counter()
    scenario = validate(Scenario, data, label)
    formation = InMemoryFormation.from_scenario(scenario, solve_clock=time.perf_counter)
    timers = [CoreTimer(c) for c in formation.companions.values()]
    steps = formation.plant.config.steps
    solve: list[float] = []
    core: list[float] = []
    flight_started = time.perf_counter()
    for _ in range(steps):
        formation.step()
        formation.plant.truth_rows.clear()
        formation.plant.tlog.clear()
        solve.extend(c.last_solve_time_us for c in formation.companions.values())
        core.extend(t.take_us() for t in timers)
    ended = time.perf_counter()
    return BenchResult(
        label,
        len(data["vehicles"]),
        "one process",
        steps,
        ended - flight_started,
        ended - started,
        _percentiles([]),
        _percentiles(core),
        _percentiles(solve),
        0,
    )


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def format_results(results: list[BenchResult], dt_s: float) -> str:
    def us(value: float | None) -> str:
        return "-" if value is None else f"{value:.0f}"

    lines = [
        f"{'scenario':10} {'UAVs':>4} {'how':16} {'steps':>6} {'flight s':>8} {'steps/s':>8} "
        f"{'x real time':>11} {'command s':>9} {'x rt':>5} {'cam->sp p50/p99/max us':>23} "
        f"{'core p50/p99 us':>16} {'solve p50/p99 us':>17} {'late':>5} {'late %':>6}"
    ]
    for r in results:
        latency = "/".join(us(r.latency_us[k]) for k in ("p50", "p99", "max"))
        core = "/".join(us(r.core_us[k]) for k in ("p50", "p99"))
        solve = "/".join(us(r.solve_us[k]) for k in ("p50", "p99"))
        lines.append(
            f"{r.label:10} {r.uavs:>4} {r.how:16} {r.steps:>6} {r.wall_s:>8.2f} "
            f"{r.steps_per_s:>8.0f} {r.steps_per_s * dt_s:>11.1f} {r.command_wall_s:>9.2f} "
            f"{r.command_steps_per_s * dt_s:>5.1f} {latency:>23} {core:>16} {solve:>17} "
            f"{r.late_or_missed:>5} {100.0 * r.late_fraction:>6.2f}"
        )
    one = {r.label: r for r in results if r.mode == "one process"}
    for r in results:
        if r.mode == "processes" and r.label in one:
            ratio = r.steps_per_s / one[r.label].steps_per_s
            lines.append(f"{r.label}: {r.how} fly at {ratio:.2f} of the one-process speed")
    lines.append(
        "flight s: the plant's first step to its last; command s: the whole run, start-up "
        "and shutdown included; x rt: real-time factor of the command; late: lockstep "
        "steps that timed out, real-time steps run more than a step late; xK: K companions "
        "per process"
    )
    lines.append(
        "core: the companion core's calls per setpoint, without the sockets; "
        "solve: its estimator and controller"
    )
    stamps = sorted(set().union(*(r.arrival_stamps for r in results)))
    for stamp in stamps:
        lines.append(f"cam->sp: from {ARRIVAL_STAMPS.get(stamp, stamp)} to after the sendto")
    measured = [r for r in results if r.companion_peak_mb is not None]
    if measured:
        lines.append("")
        lines.append(
            f"{'scenario':10} {'UAVs':>4} {'how':16} {'companion MB':>12} {'MB per UAV':>10} "
            f"{'companion ready s':>17} {'start s':>7} {'plant MB':>8}"
        )
        for r in measured:
            assert r.companion_peak_mb is not None
            ready = "-" if r.companion_ready_s is None else f"{r.companion_ready_s:.2f}"
            start = "-" if r.start_s is None else f"{r.start_s:.2f}"
            plant = "-" if r.plant_peak_mb is None else f"{r.plant_peak_mb:.0f}"
            lines.append(
                f"{r.label:10} {r.uavs:>4} {r.how:16} {r.companion_peak_mb:>12.0f} "
                f"{r.companion_peak_mb / r.per_process:>10.1f} {ready:>17} {start:>7} {plant:>8}"
            )
        lines.append(
            "companion MB: the largest companion process's peak resident memory (VmHWM), "
            "MB per UAV: that over the companions it hosts; ready: the slowest companion's "
            "process start to its first datagram (imports, sockets); start: the plant's "
            "process start to its first step (it waits for every companion)"
        )
    return "\n".join(lines)


def results_json(results: list[BenchResult], dt_s: float) -> str:
    """The results as JSON, one object per run, with the derived speeds."""
    rows = []
    for r in results:
        row: dict[str, Any] = {
            k: (sorted(v) if isinstance(v, frozenset) else v) for k, v in vars(r).items()
        }
        row.update(
            steps_per_s=r.steps_per_s,
            real_time_factor=r.steps_per_s * dt_s,
            command_real_time_factor=r.command_steps_per_s * dt_s,
            late_fraction=r.late_fraction,
        )
        rows.append(row)
    return json.dumps({"dt_s": dt_s, "runs": rows}, indent=2)


def _sizes(data: dict[str, Any], choices: Sequence[PerProcess]) -> list[int]:
    """The companions per process each choice gives this scenario, each size once."""
    companions = sum(1 for v in data["vehicles"] if v.get("companion", True))
    return list(dict.fromkeys(per_process(k, companions) for k in choices))


def run_bench(
    scenarios: list[str],
    uavs: list[int],
    duration_s: float | None,
    realtime: bool,
    out: Path,
    loopback: bool = False,
    as_json: bool = False,
    companions_per_process: Sequence[PerProcess] = ("auto",),
) -> str:
    out.mkdir(parents=True, exist_ok=True)
    results: list[BenchResult] = []
    cases: list[tuple[str, dict[str, Any]]] = []
    for name in scenarios:
        path = Path(name) if name.endswith(".yaml") else CONFIGS / f"{name}.yaml"
        data = load_scenario_mapping(path)  # a path's ``base:`` merged, as ``run`` does
        if duration_s is not None:
            data["duration_s"] = duration_s
        cases.append((str(data["name"]), data))
    for n in uavs:
        cases.append((f"grid{n}", generated_scenario(n, duration_s or 10.0)))
    for label, data in cases:
        sizes = _sizes(data, companions_per_process)
        for k in sizes:
            results.append(bench_processes(label, data, out, True, k))
        results.append(bench_in_memory(label, data))
        if realtime:
            for k in sizes:
                results.append(bench_processes(label, data, out, False, k))
    dt_s = float(cases[0][1]["dt_s"]) if cases else 0.01
    if as_json:
        return results_json(results, dt_s)
    parts = [format_results(results, dt_s)] if cases else []
    if loopback:
        from formation.loopback import format_costs, measure_all

        parts.append(format_costs(measure_all()))
    return "\n\n".join(parts)
