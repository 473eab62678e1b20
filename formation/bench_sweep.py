"""``formation bench --sweep N``: the wall time of one N-run sweep (case 1's seeds
0..N-1, in memory) on 1 worker and on more, and the ratio -- a figure printed, never a
timed test. Cluster start-up and shutdown are counted: they are part of a sweep."""

from __future__ import annotations

import io
import shutil
import time
from collections.abc import Sequence
from pathlib import Path

from formation.sweep import run_sweep


def bench_sweep(
    scenario: Path,
    runs: int,
    workers: Sequence[int],
    out: Path,
    duration_s: float | None = None,
) -> str:
    walls: dict[int, float] = {}
    overrides = {"duration_s": duration_s} if duration_s is not None else {}
    for count in workers:
        folder = out / f"sweep-{runs}-runs-{count}-workers"
        shutil.rmtree(folder, ignore_errors=True)
        started = time.perf_counter()
        outcome = run_sweep(
            scenario, [], range(runs), folder, workers=count, overrides=overrides,
            terminal=io.StringIO(),
        )  # fmt: skip
        walls[count] = time.perf_counter() - started
        if outcome.failed:
            raise RuntimeError(f"{outcome.failed} of the bench's runs failed: see {folder}")
    first = workers[0]
    lines = [f"sweep of {runs} runs of {scenario.name} (in memory, seeds 0..{runs - 1}):"]
    for count, wall in walls.items():
        lines.append(
            f"  {count} worker{'s' if count > 1 else ' '}  {wall:7.1f} s   "
            f"{wall / runs:5.2f} s/run   {wall / walls[first]:.2f} of {first} worker's time"
        )
    return "\n".join(lines)
