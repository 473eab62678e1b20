"""``formation run``: fly a scenario with the plant and one companion process per UAV.

The orchestrator validates the scenario, writes the exact scenario it runs
into the run directory (``scenario.yaml``, overrides applied), starts the
plant, then the companions, shows the plant's progress, and stops
everything -- at the end of the scenario, when the plant fails, or on
Ctrl-C -- plant first so that its records are complete. A companion that
dies does not end the run (``formation.supervision``): the run flies its
duration and then fails, naming it, unless a restart made good. Then it
computes ``metrics.json`` and the plots from what was recorded, and prints
the summary.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import io
import json
import os
import select
import signal
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import yaml

from formation.config_loading import ConfigError, validate
from formation.processes import FORMATION, Child, stop_all
from formation.scenario import OVERRIDE_FLAGS, Scenario, load_scenario_mapping, plant_config
from formation.supervision import Companion, Supervisor
from formation.workers import PerProcess, WorkerMember, groups, per_process
from mavlink_dialect import ports
from mavlink_dialect.config_base import Address
from mavlink_dialect.control_pipe import PipeLines

STALL_S = 60.0
"""A plant that reports no progress for this long (after its start-up wait) has hung."""


@dataclass(frozen=True)
class RunOutcome:
    run_dir: Path
    completed: bool
    """The plant flew the whole duration (not interrupted, no child failed)."""
    metrics: dict[str, Any] | None
    message: str


def default_run_dir(name: str, now: dt.datetime | None = None) -> Path:
    stamp = (now or dt.datetime.now(dt.UTC)).strftime("%Y%m%dT%H%M%SZ")
    return Path("runs") / f"{name}-{stamp}"


def prepare(
    scenario_path: Path,
    overrides: dict[str, Any],
    out: Path | None,
    suffix: str | None = None,
    gcs: Address | None = None,
    starts_companions: bool = True,
) -> tuple[Scenario, Path, Path]:
    """Validate (the signing keys and the ground-station link included, and with
    ``starts_companions``, as for ``formation run``, no ``companion_address``), pick the
    run directory, and write the scenario that will run into it."""
    data = load_scenario_mapping(scenario_path)
    data.update(overrides)
    given = {key: OVERRIDE_FLAGS.get(key, key) for key in overrides}
    scenario = validate(Scenario, data, str(scenario_path), given)
    scenario.check_signing_keys()  # before any process or directory: one line, exit 2
    if starts_companions:
        scenario.refuse_companion_addresses("formation run", str(scenario_path))
    plant_config(scenario, gcs)  # refuses a ground-station port that is a vehicle's
    run_dir = out or default_run_dir(f"{scenario.name}-{suffix}" if suffix else scenario.name)
    run_dir.mkdir(parents=True, exist_ok=True)
    resolved = run_dir / "scenario.yaml"
    if scenario_path.resolve() != resolved.resolve() or overrides:
        # Atomically: companions started beside the plant may be reading it.
        partial = resolved.with_suffix(".yaml.partial")
        partial.write_text(yaml.safe_dump(_plain(data), sort_keys=False))
        os.replace(partial, resolved)
    return scenario, run_dir, resolved


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


@contextlib.contextmanager
def _interrupts() -> Iterator[list[int]]:
    received: list[int] = []

    def handler(signum: int, _frame: FrameType | None) -> None:
        received.append(signum)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


class Progress:
    """The plant's ``progress`` lines, shown on one terminal line (or every few seconds)."""

    def __init__(self, stream: TextIO, duration_s: float) -> None:
        self.stream = stream
        self.duration_s = duration_s
        self.tty = stream.isatty()
        self._last_print = 0.0

    def update(self, line: str) -> None:
        fields = dict(part.split("=", 1) for part in line.split()[1:] if "=" in part)
        text = f"  t = {float(fields.get('t', 0)):7.2f} / {self.duration_s:g} s   "
        text += f"real-time factor {float(fields.get('rtf', 0)):6.1f}"
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + text)
            self.stream.flush()
        elif now - self._last_print >= 5.0:
            self._last_print = now
            print(text, file=self.stream, flush=True)

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def run_formation(
    scenario_path: Path,
    *,
    lockstep: bool,
    out: Path | None = None,
    overrides: dict[str, Any] | None = None,
    gcs: Address | None = None,
    terminal: TextIO | None = sys.stdout,
    plots: bool = True,
    companions_per_process: PerProcess = "auto",
) -> RunOutcome:
    """Fly the scenario; ``terminal`` None runs quietly, ``plots`` False skips the figures;
    ``companions_per_process``: see ``formation.workers``."""
    started = time.monotonic()
    if terminal is None:
        terminal = io.StringIO()  # quiet: the summary is a few lines, kept and dropped
    if gcs is None and not lockstep:
        gcs = Address(host=ports.DEFAULT_HOST, port=ports.GCS_PORT)
    scenario, run_dir, resolved = prepare(scenario_path, overrides or {}, out, gcs=gcs)
    clock = ["--lockstep" if lockstep else "--realtime"]
    plant_args = [*FORMATION, "plant", "--scenario", str(resolved), "--out", str(run_dir)]
    plant_args += [*clock, "--progress", "--supervised"]
    if gcs is not None:
        plant_args += ["--gcs", f"udpout:{gcs.host}:{gcs.port}"]
    print(
        f"{scenario.name}: {len(scenario.vehicles)} UAVs, {scenario.duration_s:g} s, "
        f"{'lockstep' if lockstep else 'real time'} -> {run_dir}",
        file=terminal,
        flush=True,
    )
    if gcs is not None:
        print(f"  ground station link: udpout:{gcs.host}:{gcs.port}", file=terminal)
    plant = Child("plant", plant_args, run_dir, capture_stdout=True, control=True)

    def start_companion(sysid: int, restarted: bool) -> Child:
        args = [*FORMATION, "companion", "--scenario", str(resolved), "--uav", str(sysid)]
        args += [*clock, "--stats", str(run_dir / f"companion-{sysid}.json")]
        name = f"companion-{sysid}"
        return Child(name, args, run_dir, capture_stdout=False, append_log=restarted)

    sysids = [v.sysid for v in scenario.vehicles if v.companion]
    size = per_process(companions_per_process, len(sysids))

    def start_workers() -> dict[int, Companion]:
        started: dict[int, Companion] = {}
        for n, group in enumerate(groups(sysids, size), start=1):
            args = [*FORMATION, "companion", "--scenario", str(resolved), "--uavs"]
            args += [*map(str, group), *clock, "--control"]
            args += ["--stats", str(run_dir / "companion-{sysid}.json")]
            worker = Child(
                f"companion-worker-{n}", args, run_dir, capture_stdout=False, control=True
            )
            started.update({sysid: WorkerMember(worker, sysid) for sysid in group})
        return started

    if size > 1:
        print(
            f"  companions: {size} per process, {len(groups(sysids, size))} processes",
            file=terminal,
        )
    first = start_workers() if size > 1 else None
    supervisor = Supervisor(scenario, start_companion, plant, first)
    progress = Progress(terminal, scenario.duration_s)
    lines = _LineReader(plant.stdout.fileno())
    failure = ""
    interrupted = False
    # A lockstep run takes as long as it takes; only a plant that stops progressing
    # is stopped. Before its first progress line it may wait for its companions.
    deadline = time.monotonic() + scenario.lockstep.startup_timeout_s + STALL_S
    with _interrupts() as signals:
        try:
            while plant.poll() is None:
                if signals:
                    interrupted = True
                    break
                for line in lines.read(0.2):
                    if line.startswith("progress"):
                        progress.update(line)
                        deadline = time.monotonic() + STALL_S
                    elif line.startswith("event "):
                        _on_event(supervisor, line, terminal)
                        deadline = time.monotonic() + scenario.lockstep.startup_timeout_s + STALL_S
                supervisor.check()
                if time.monotonic() > deadline:
                    failure = f"the plant reported no progress for {STALL_S:g} s"
                    break
            for line in lines.read(0.0):  # what the plant said as it ended
                if line.startswith("event "):
                    _on_event(supervisor, line, terminal)
            supervisor.check()
        finally:
            stop_all([plant, *(c for c in supervisor.children if c.poll() is None)])
            progress.done()
            for child in (plant, *supervisor.children):
                child.close()
    plant_code = plant.popen.returncode
    if plant_code not in (0, None) and not failure and not interrupted:
        failure = f"the plant exited with {plant_code}: {plant.log_tail()}"
    failure = "; ".join(part for part in (failure, supervisor.failure()) if part)
    completed = not failure and not interrupted
    metrics = _results(
        scenario, run_dir, lockstep, terminal, plots, command_wall_s=time.monotonic() - started
    )
    for note in supervisor.notes():
        print(f"note: {note}", file=terminal)
    if interrupted:
        message = "interrupted: results cover what was flown"
    elif failure:
        message = f"failed: {failure}"
    else:
        message = "completed"
    return RunOutcome(run_dir, completed, metrics, message)


def _on_event(supervisor: Supervisor, line: str, terminal: TextIO) -> None:
    """``event KIND uav=SYSID t=SECONDS`` from the plant."""
    words = line.split()
    fields = dict(word.split("=", 1) for word in words[2:] if "=" in word)
    try:
        kind, sysid, t_s = words[1], int(fields["uav"]), float(fields["t"])
    except (IndexError, KeyError, ValueError):
        return
    supervisor.on_event(kind, sysid, t_s)
    print(f"\n  t = {t_s:7.2f} s: UAV {sysid}: {kind.replace('_', ' ')}", file=terminal)


class _LineReader:
    """Whole lines from a pipe, without blocking past a timeout."""

    def __init__(self, fd: int) -> None:
        self.pipe = PipeLines(fd)

    def read(self, timeout_s: float) -> list[str]:
        if self.pipe.closed:
            if timeout_s > 0:
                time.sleep(timeout_s)
            return []
        select.select([self.pipe.fd], [], [], timeout_s)
        return self.pipe.read()


def _results(
    scenario: Scenario,
    run_dir: Path,
    lockstep: bool,
    terminal: TextIO,
    plots: bool,
    command_wall_s: float | None = None,
) -> dict[str, Any] | None:
    """metrics.json and the plots from the run directory, and the summary on the terminal."""
    from formation.extras import EXTRA, available
    from formation.metrics import compute_metrics
    from formation.metrics_files import write_metrics
    from formation.run_records import read_statuses, read_truth
    from formation.summary import format_summary

    truth_path = run_dir / "truth.csv"
    if not truth_path.exists():
        return None
    truth = read_truth(truth_path)
    statuses = read_statuses(run_dir / "telemetry.tlog")
    counters = _json(run_dir / "counters.json")
    companion_stats = {
        v.sysid: _json(run_dir / f"companion-{v.sysid}.json") for v in scenario.vehicles
    }
    runner = (counters or {}).get("runner", {})
    metrics = compute_metrics(
        scenario,
        truth,
        statuses,
        counters or {},
        {k: v for k, v in companion_stats.items() if v is not None},
        mode="lockstep" if lockstep else "realtime",
        wall_s=float(runner.get("wall_s") or 0.0),
        command_wall_s=command_wall_s,
    )
    write_metrics(run_dir, metrics)
    print(format_summary(metrics), file=terminal)
    print(f"\nrun directory: {run_dir}", file=terminal)
    if plots and not available("matplotlib"):
        print(f"plots: skipped (matplotlib is not installed: {EXTRA})", file=terminal)
    elif plots:
        from formation.plots import make_all_plots

        made = make_all_plots(run_dir, scenario, truth, statuses)
        print("plots: " + ", ".join(p.name for p in made), file=terminal)
    return metrics


def report(run_dir: Path, terminal: TextIO = sys.stdout, plots: bool = True) -> dict[str, Any]:
    """Metrics and plots of a run directory written by ``formation plant`` or ``run``."""
    from formation.scenario import load_scenario

    scenario = load_scenario(run_dir / "scenario.yaml", keys=False)
    counters = _json(run_dir / "counters.json") or {}
    lockstep = counters.get("runner", {}).get("mode", "lockstep") == "lockstep"
    try:
        metrics = _results(scenario, run_dir, lockstep, terminal, plots)
    except (ValueError, KeyError) as exc:
        raise ConfigError(f"{run_dir}: its records cannot be read: {exc}") from None
    if metrics is None:
        raise ConfigError(f"{run_dir}: no truth.csv: not a run directory")
    return metrics


def _json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None
