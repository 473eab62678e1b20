"""``formation run`` for tests: to its end (``run_to_end``; several side by side,
``run_all_to_end``; in the background, ``start_to_end`` and ``start_all_to_end``), or
a real-time one for ground-station tests, always stopped (``live_formation``)."""

from __future__ import annotations

import contextlib
import signal
import subprocess
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tests.support.ports import free_udp_block
from tests.support.processes import FORMATION, Process, started
from tests.support.scenarios import ports_of, scenario_dict, write_scenario

RunResult = tuple[Path, int, str]
"""A run to its end: its directory, its exit status and what it printed."""


@dataclass
class LiveRun:
    process: Process
    run_dir: Path
    scenario: Path
    gcs_port: int
    link_base_port: int


@contextlib.contextmanager
def live_formation(
    tmp: Path,
    base: str = "case1",
    duration_s: float = 300.0,
    *,
    plots: bool = False,
    **changes: Any,
) -> Iterator[LiveRun]:
    """``formation run`` in real time with its ground-station link aimed at a free port.

    Stopped with SIGINT (as Ctrl-C) when the block ends. Without its plots unless
    ``plots`` (no test of a live run looks at them; they cost seconds as it ends).
    """
    path = write_scenario(tmp, scenario_dict(base, duration_s=duration_s, **changes))
    gcs_port = free_udp_block(1)
    run_dir = tmp / "run"
    args = [*FORMATION, "run", str(path), "--realtime", "--out", str(run_dir)]
    args += ["--gcs", f"udpout:127.0.0.1:{gcs_port}"]
    if not plots:
        args.append("--no-plots")
    with started(args, tmp, "formation-run") as process:
        yield LiveRun(process, run_dir, path, gcs_port, ports_of(path)[0])
        process.signal(signal.SIGINT)
        process.wait(60)


def run_to_end(tmp: Path, data: dict[str, Any], name: str, *extra: str) -> RunResult:
    """``formation run`` of ``data`` (with its own free ports) into ``tmp/name``: the run
    directory, the exit status and what it printed (pass ``--no-plots`` in ``extra``
    where no test looks at them: they cost ~2.5 s a run)."""
    path = write_scenario(tmp, data, f"{name}.yaml")
    return _run(path, tmp / name, extra)


RunSpec = tuple[dict[str, Any], str, *tuple[str, ...]]
"""What ``run_to_end`` takes after ``tmp``: the scenario, the name and any extra flags."""


def run_all_to_end(tmp: Path, runs: Sequence[RunSpec], at_once: int = 2) -> list[RunResult]:
    """``run_to_end`` of each of ``runs``, ``at_once`` of them at a time, in their order.

    For lockstep runs only: they fly the same truth whatever the load (a real-time run
    would not). Each scenario gets its ports before any starts.
    """
    return [future.result() for future in start_all_to_end(tmp, runs, at_once)]


def start_all_to_end(
    tmp: Path, runs: Sequence[RunSpec], at_once: int = 2
) -> list[Future[RunResult]]:
    """``run_all_to_end`` in the background: each run's result once it ends, so that a
    test can compute meanwhile what it compares them with. Each scenario is written
    (``tmp/NAME.yaml``) before this returns."""
    paths = [write_scenario(tmp, data, f"{name}.yaml") for data, name, *_ in runs]
    pool = ThreadPoolExecutor(max_workers=at_once)
    futures = [
        pool.submit(_run, path, tmp / name, tuple(extra))
        for path, (_, name, *extra) in zip(paths, runs, strict=True)
    ]
    pool.shutdown(wait=False)  # its threads end with the runs
    return futures


def start_to_end(tmp: Path, data: dict[str, Any], name: str, *extra: str) -> Future[RunResult]:
    """``run_to_end`` in the background: its result once it ends, so that a test can
    compute meanwhile what it compares the run with (a lockstep run only)."""
    (future,) = start_all_to_end(tmp, [(data, name, *extra)], at_once=1)
    return future


def _run(path: Path, out: Path, extra: Sequence[str]) -> RunResult:
    result = subprocess.run(
        [*FORMATION, "run", str(path), "--out", str(out), *extra],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    return out, result.returncode, result.stdout + result.stderr
