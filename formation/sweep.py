"""``formation sweep``: many runs of a scenario on Dask distributed, one row each in a
results table that an interrupted sweep resumes from.

The runs (``formation.sweep_grid``) go to a ``dask.distributed`` cluster: a
``LocalCluster`` of ``workers`` single-threaded worker processes by default (one run at
a time each: a run is one Python thread's work), or the scheduler at ``scheduler``
(``tcp://HOST:8786``), whose workers need the project installed (``pip install
formation-sitl``) and, in ``processes`` mode, free loopback ports. Each finished run
appends its row (``formation.sweep_table``) as it arrives; runs already in the table
(the same settings and seed: ``run_id``) are not run again. ``sweep.json`` in the
output folder records what was swept; a folder that holds another sweep is refused.
"""

from __future__ import annotations

import contextlib
import json
import logging
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from formation.config_loading import ConfigError
from formation.sweep_grid import Setting, sweep_runs
from formation.sweep_table import ResultsTable
from formation.sweep_worker import Mode, run_one

SPEC_FILE = "sweep.json"


@dataclass(frozen=True)
class SweepOutcome:
    out_dir: Path
    runs: int
    skipped: int
    """Already in the table when the sweep started."""
    ran: int
    failed: int
    lost: int = 0
    """Runs whose worker or connection was lost: no row, a resumed sweep runs them."""
    failed_before: int = 0
    """Error rows already in the table."""


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[Any]:
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=20)
        except (OSError, ValueError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot reach it ({exc})") from None
        with client:
            yield client
        return
    with (
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.CRITICAL,  # a closing worker's heartbeat is no news
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def _check_spec(out_dir: Path, spec: dict[str, Any]) -> None:
    path = out_dir / SPEC_FILE
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            raise ConfigError(f"{path}: unreadable; not a sweep folder?") from None
        if old != spec:
            raise ConfigError(f"{out_dir}: holds another sweep ({SPEC_FILE} differs); use --out")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(spec, indent=2) + "\n")
    except OSError as exc:
        raise ConfigError(f"{out_dir}: cannot write there: {exc.strerror}") from None


def run_sweep(
    scenario_path: Path,
    settings: list[Setting],
    seeds: range,
    out_dir: Path,
    *,
    mode: Mode = "inmemory",
    workers: int = 1,
    scheduler: str | None = None,
    overrides: dict[str, Any] | None = None,
    fixed: tuple[tuple[str, Any], ...] = (),
    terminal: TextIO = sys.stderr,
) -> SweepOutcome:
    runs = sweep_runs(scenario_path, settings, seeds, overrides, fixed)
    spec = {
        "scenario": str(scenario_path.resolve()),
        "scenario_sha256": _digest(runs[0].data if runs else {}),
        "settings": {s.key: list(s.values) for s in settings},
        "seeds": [seeds.start, seeds.stop],
        "mode": mode,
        "overrides": overrides or {},
        "fixed": {key: value for key, value in fixed},
    }
    _check_spec(out_dir, spec)
    try:
        table = ResultsTable(out_dir)
    except (OSError, ValueError) as exc:  # pyarrow's errors are ValueErrors (ArrowInvalid)
        raise ConfigError(f"{out_dir}: its results table cannot be read: {exc}") from None
    done = table.done
    pending = [r for r in runs if r.run_id not in done]
    skipped = len(runs) - len(pending)
    print(
        f"sweep: {len(runs)} runs ({len(runs) // len(seeds)} cells x {len(seeds)} seeds), "
        f"{skipped} already in {out_dir}, {len(pending)} to run, {mode}, "
        + (f"scheduler {scheduler}" if scheduler else f"{workers} workers"),
        file=terminal,
        flush=True,
    )
    failed = lost = 0
    failed_before = sum(1 for r in table.rows if r.get("status") != "ok")
    if pending:
        from distributed import as_completed
        from tqdm import tqdm

        payloads = [
            {"run_id": r.run_id, "cell": list(r.cell), "seed": r.seed, "data": r.data,
             "mode": mode, "runs_dir": str((out_dir / "runs").resolve())}
            for r in pending
        ]  # fmt: skip
        by_future = {}
        with (
            dask_client(workers, scheduler) as client,
            tqdm(
                total=len(pending), file=terminal, unit="run", desc="sweep", mininterval=1.0
            ) as bar,
        ):
            futures = client.map(run_one, payloads, pure=False)
            by_future = dict(zip(futures, payloads, strict=True))
            for future in as_completed(futures):
                payload = by_future[future]
                try:
                    row = future.result()
                except Exception as exc:  # the worker or the connection, not the run
                    lost += 1
                    print(f"sweep: run {payload['run_id']} lost ({type(exc).__name__}: {exc}); "
                          "run the sweep again to fly it", file=terminal)  # fmt: skip
                    bar.update()
                    continue
                failed += row["status"] != "ok"
                table.append(row)
                bar.set_postfix(failed=failed)
                bar.update()
    return SweepOutcome(
        out_dir, len(runs), skipped, len(pending) - lost, failed, lost, failed_before
    )


def _digest(data: dict[str, Any]) -> str:
    """The scenario's content (seed aside): an edited scenario is another sweep."""
    import hashlib

    plain = {k: v for k, v in data.items() if k != "seed"}
    text = json.dumps(plain, sort_keys=True, default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
