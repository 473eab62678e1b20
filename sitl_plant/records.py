"""Files a plant run leaves in its run directory.

* ``truth.csv`` -- every step's true state and applied input of every UAV
  (columns ``core.TRUTH_COLUMNS``), floats written with ``repr`` so that the
  file round-trips exactly and two identical runs give identical bytes;
* ``telemetry.tlog`` -- every valid MAVLink frame sent or received on every
  link, each preceded by its time as a big-endian uint64 of microseconds,
  the format pymavlink's ``mavlogdump.py`` reads; the time is simulation
  time (1970-01-01 is t = 0);
* ``counters.json`` -- what was accepted, refused, clipped, missed, dropped.

Files are buffered and flushed at close; the runner closes them on every
exit path, signals included.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from sitl_plant.core import TRUTH_COLUMNS, PlantCore

TRUTH_FILE = "truth.csv"
TLOG_FILE = "telemetry.tlog"
COUNTERS_FILE = "counters.json"


class RunRecords:
    """Open record files of one plant run; ``drain`` moves the core's records to disk."""

    def __init__(self, out_dir: Path) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        self.out_dir = out_dir
        self._truth = open(out_dir / TRUTH_FILE, "w", encoding="ascii", newline="\n")  # noqa: SIM115
        self._truth.write(",".join(TRUTH_COLUMNS) + "\n")
        self._tlog = open(out_dir / TLOG_FILE, "wb")  # noqa: SIM115

    def drain(self, core: PlantCore) -> None:
        if core.truth_rows:
            self._truth.write("".join(format_truth_row(row) for row in core.truth_rows))
            core.truth_rows.clear()
        if core.tlog:
            self._tlog.write(b"".join(core.tlog))
            core.tlog.clear()

    def close(self, core: PlantCore, extra: dict[str, Any] | None = None) -> None:
        try:
            self.drain(core)
        finally:
            self._truth.close()
            self._tlog.close()
        counters = core.counters_dict()
        counters.update(extra or {})
        (self.out_dir / COUNTERS_FILE).write_text(json.dumps(counters, indent=2) + "\n")


def format_truth_row(row: tuple[Any, ...]) -> str:
    return ",".join(map(repr_field, row)) + "\n"


def repr_field(value: Any) -> str:
    return value if isinstance(value, str) else repr(value)
