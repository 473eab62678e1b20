"""``formation bench``: how fast formations fly here, as figures (never as a test).

For each scenario it flies the formation twice in lockstep -- as separate
processes over UDP (``formation run``'s machinery, without plots) and in one
process without sockets (``formation.inmemory``) -- and, optionally, in real
time. It prints steps per second, the real-time factor, the ratio of the two
lockstep runs, and the companions' latency from a reference camera packet's
arrival to the departure of the setpoint computed with it, and their solve
time (percentiles over all companions).

``--uavs N`` adds a generated scenario of N UAVs (``generated_scenario``): a
grid behind a leader on case 1's path, cameras that see each UAV's few grid
neighbours, ports from 20000.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from formation.config_loading import load_mapping, validate
from formation.inmemory import InMemoryFormation
from formation.scenario import Scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@dataclass(frozen=True)
class BenchResult:
    label: str
    uavs: int
    mode: str
    steps: int
    wall_s: float
    latency_us: dict[str, float | None]
    solve_us: dict[str, float | None]
    late_or_missed: int

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.wall_s if self.wall_s > 0 else math.nan


def generated_scenario(n: int, duration_s: float) -> dict[str, Any]:
    """N UAVs in a grid 2 m apart behind case 1's leader, each following its neighbour.

    Columns of ``ceil(sqrt(n))``: the front row is an echelon (each follows the
    one to its left, 2 m east of it), every other UAV follows the one ahead of
    it (2 m north of it). They start in their slots. Cameras see 2.5 m all
    around, so each UAV detects its two to four grid neighbours.
    """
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
        lockstep={"startup_timeout_s": 30.0 + 2.0 * n},  # every companion imports scipy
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


def bench_processes(label: str, data: dict[str, Any], out: Path, lockstep: bool) -> BenchResult:
    from formation.run import run_formation

    path = out / f"{label}.yaml"
    path.write_text(yaml.safe_dump(_plain(data), sort_keys=False))
    outcome = run_formation(
        path,
        lockstep=lockstep,
        out=out / f"{label}-{'lockstep' if lockstep else 'realtime'}",
        plots=False,
        terminal=None,
    )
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
        _pooled(outcome.run_dir, "camera_to_setpoint_us"),
        _pooled(outcome.run_dir, "solve_time_us"),
        int(missed),
    )


def bench_in_memory(label: str, data: dict[str, Any]) -> BenchResult:
    scenario = validate(Scenario, data, label)
    formation = InMemoryFormation.from_scenario(scenario, solve_clock=time.perf_counter)
    steps = formation.plant.config.steps
    solve: list[float] = []
    started = time.perf_counter()
    for _ in range(steps):
        formation.step()
        formation.plant.truth_rows.clear()
        formation.plant.tlog.clear()
        solve.extend(c.last_solve_time_us for c in formation.companions.values())
    wall = time.perf_counter() - started
    return BenchResult(
        label,
        len(data["vehicles"]),
        "one process",
        steps,
        wall,
        _percentiles([]),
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
        f"{'scenario':10} {'UAVs':>4} {'how':12} {'steps':>6} {'wall s':>7} {'steps/s':>8} "
        f"{'x real time':>11} {'cam->sp p50/p99/max us':>24} {'solve p50/p99 us':>17} {'late':>5}"
    ]
    for r in results:
        latency = "/".join(us(r.latency_us[k]) for k in ("p50", "p99", "max"))
        solve = "/".join(us(r.solve_us[k]) for k in ("p50", "p99"))
        lines.append(
            f"{r.label:10} {r.uavs:>4} {r.mode:12} {r.steps:>6} {r.wall_s:>7.2f} "
            f"{r.steps_per_s:>8.0f} {r.steps_per_s * dt_s:>11.1f} {latency:>24} {solve:>17} "
            f"{r.late_or_missed:>5}"
        )
    by_label: dict[str, dict[str, BenchResult]] = {}
    for r in results:
        by_label.setdefault(r.label, {})[r.mode] = r
    for label, modes in by_label.items():
        if "processes" in modes and "one process" in modes:
            ratio = modes["processes"].steps_per_s / modes["one process"].steps_per_s
            lines.append(f"{label}: processes fly at {ratio:.2f} of the one-process speed")
    return "\n".join(lines)


def run_bench(
    scenarios: list[str], uavs: list[int], duration_s: float | None, realtime: bool, out: Path
) -> str:
    out.mkdir(parents=True, exist_ok=True)
    results: list[BenchResult] = []
    cases: list[tuple[str, dict[str, Any]]] = []
    for name in scenarios:
        data = (
            load_mapping(CONFIGS / f"{name}.yaml")
            if not name.endswith(".yaml")
            else load_mapping(Path(name))
        )
        if duration_s is not None:
            data["duration_s"] = duration_s
        cases.append((str(data["name"]), data))
    for n in uavs:
        cases.append((f"grid{n}", generated_scenario(n, duration_s or 10.0)))
    for label, data in cases:
        results.append(bench_processes(label, data, out, lockstep=True))
        results.append(bench_in_memory(label, data))
        if realtime:
            results.append(bench_processes(label, data, out, lockstep=False))
    return format_results(results, float(cases[0][1]["dt_s"]) if cases else 0.01)
