"""A run directory's metrics: read its files, compute (``formation.metrics``), write
``metrics.json``.

The one place that joins the three: ``formation.run_records`` reads the run's
files, ``formation.metrics`` computes from what they hold without touching a file,
``formation.summary`` formats the result for the terminal.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from formation.metrics import Mode, compute_metrics
from formation.run_records import read_companion_stats, read_counters, read_statuses, read_truth
from formation.scenario import Scenario
from sitl_plant.records import COUNTERS_FILE, TLOG_FILE, TRUTH_FILE

METRICS_FILE = "metrics.json"


def run_metrics(
    run_dir: Path,
    scenario: Scenario,
    mode: Mode,
    wall_s: float | None = None,
    command_wall_s: float | None = None,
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
        command_wall_s,
    )


def write_metrics(run_dir: Path, metrics: Mapping[str, Any]) -> Path:
    """``metrics.json`` in ``run_dir``; refuses NaN (JSON has none)."""
    path = run_dir / METRICS_FILE
    path.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path
