"""A sweep's results table: one row per finished run, in ``results.parquet`` (pyarrow)
and ``results.csv``, both written again (atomically) after every run, so that an
interrupted sweep keeps every row it finished and resumes after them.

Columns: ``run_id``, ``seed``, ``mode``, one ``set:<key>`` per swept key, the metric
columns of ``formation.sweep_worker.METRIC_COLUMNS``, ``status`` (``ok`` or ``error``),
``error`` (its last line), ``wall_s``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

RESULTS_PARQUET = "results.parquet"
RESULTS_CSV = "results.csv"


def _column(values: list[Any]) -> list[Any]:
    """A swept key's values as one type: numbers as floats, anything else as text."""
    present = [v for v in values if v is not None]
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in present)
    if numeric:
        return [None if v is None else float(v) for v in values]
    if all(isinstance(v, bool) for v in present) or all(isinstance(v, str) for v in present):
        return values
    # as text: what is text already stays so (a resumed sweep's rows read back)
    return [v if v is None or isinstance(v, str) else json.dumps(v, sort_keys=True) for v in values]


class ResultsTable:
    def __init__(self, out_dir: Path) -> None:
        self.out_dir = out_dir
        self.rows: list[dict[str, Any]] = (
            read_rows(out_dir) if (out_dir / RESULTS_PARQUET).exists() else []
        )

    @property
    def done(self) -> set[str]:
        return {str(r["run_id"]) for r in self.rows}

    def append(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        self.write()

    def write(self) -> None:
        import pyarrow as pa
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        keys: list[str] = []
        for row in self.rows:
            keys += [k for k in row if k not in keys]
        columns = {k: [row.get(k) for row in self.rows] for k in keys}
        columns = {k: _column(v) if k.startswith("set:") else v for k, v in columns.items()}
        table = pa.table(columns)
        parquet = self.out_dir / f"{RESULTS_PARQUET}.partial"
        pq.write_table(table, str(parquet))
        csv = self.out_dir / f"{RESULTS_CSV}.partial"
        pacsv.write_csv(table, str(csv))
        os.replace(parquet, self.out_dir / RESULTS_PARQUET)
        os.replace(csv, self.out_dir / RESULTS_CSV)


def read_rows(out_dir: Path) -> list[dict[str, Any]]:
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = pq.read_table(out_dir / RESULTS_PARQUET).to_pylist()
    return rows
