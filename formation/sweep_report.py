"""``formation sweep-report DIR``: per grid cell of a sweep's results table, the success
rate (every UAV settles: below the threshold and staying there to the end), the
percentiles of the formation RMS error and of the settling time, the worst
saturation; ``summary.md`` (a Markdown table), ``cells.json``, and plots: a heatmap per
metric for a two-key grid, the RMS error against the value with its p10-p90 band
for a one-key grid (matplotlib: the ``analysis`` extra).

Reads the table, computes, formats: no I/O in the computing part.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formation.sweep_table import read_rows

SUMMARY_FILE = "summary.md"
CELLS_FILE = "cells.json"


def _percentile(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def cell_statistics(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per cell (the ``set:`` columns' values), in the order first seen."""
    keys = sorted({k for row in rows for k in row if k.startswith("set:")})
    cells: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for row in rows:
        cells.setdefault(tuple(row.get(k) for k in keys), []).append(row)
    out = []
    for values, members in cells.items():
        ok = [r for r in members if r.get("status") == "ok"]
        rms = [float(r["formation_rms_m"]) for r in ok if r.get("formation_rms_m") is not None]
        settle = [float(r["max_settle_s"]) for r in ok if r.get("max_settle_s") is not None]
        saturation = [
            float(r["max_saturation_pct"]) for r in ok if r.get("max_saturation_pct") is not None
        ]
        successes = sum(bool(r.get("success")) for r in ok)
        out.append(
            {
                "cell": {k.removeprefix("set:"): v for k, v in zip(keys, values, strict=True)},
                "runs": len(members),
                "failed_runs": len(members) - len(ok),
                "success_rate": successes / len(members) if members else None,
                "rms_m": {
                    "p10": _percentile(rms, 10),
                    "p50": _percentile(rms, 50),
                    "p90": _percentile(rms, 90),
                    "max": max(rms) if rms else None,
                },
                "settle_s": {
                    "p50": _percentile(settle, 50),
                    "p90": _percentile(settle, 90),
                    "max": max(settle) if settle else None,
                    "never": len(ok) - len(settle),
                },
                "max_saturation_pct": max(saturation) if saturation else None,
            }
        )
    return out


def _f(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def markdown(cells: Sequence[dict[str, Any]]) -> str:
    keys = list(cells[0]["cell"]) if cells else []
    head = [*keys, "runs", "failed", "success", "RMS p50 m", "RMS p90 m", "RMS max m"]
    head += ["settle p50 s", "settle p90 s", "settle max s", "never settled", "sat max %"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in cells:
        rate = c["success_rate"]
        values = [str(c["cell"][k]) for k in keys] + [
            str(c["runs"]),
            str(c["failed_runs"]),
            "-" if rate is None else f"{100 * rate:.0f} %",
            _f(c["rms_m"]["p50"], 4),
            _f(c["rms_m"]["p90"], 4),
            _f(c["rms_m"]["max"], 4),
            _f(c["settle_s"]["p50"], 2),
            _f(c["settle_s"]["p90"], 2),
            _f(c["settle_s"]["max"], 2),
            str(c["settle_s"]["never"]),
            _f(c["max_saturation_pct"], 1),
        ]
        lines.append("| " + " | ".join(values) + " |")
    return "\n".join(lines) + "\n"


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None


def plots(out_dir: Path, cells: Sequence[dict[str, Any]]) -> list[Path]:
    """Line plot (one key) or heatmaps (two keys) of numeric cells; none otherwise."""
    from formation.extras import available

    keys = list(cells[0]["cell"]) if cells else []
    if not available("matplotlib") or len(keys) not in (1, 2):
        return []
    if any(_number(c["cell"][k]) is None for c in cells for k in keys):
        return []
    from formation.plots import _new_figure, _save

    made = []
    if len(keys) == 1:
        ordered = sorted(cells, key=lambda c: float(c["cell"][keys[0]]))
        x = [float(c["cell"][keys[0]]) for c in ordered]

        def band(name: str) -> list[float]:
            return [np.nan if c["rms_m"][name] is None else c["rms_m"][name] for c in ordered]

        fig = _new_figure((6.0, 4.0))
        ax = fig.add_subplot()
        ax.fill_between(x, band("p10"), band("p90"), alpha=0.3, label="p10-p90")
        ax.plot(x, band("p50"), marker="o", label="p50")
        ax.set(xlabel=keys[0], ylabel="formation RMS error, last 10 s (m)")
        ax.legend()
        made.append(_save(fig, out_dir / "rms_vs_value.png"))
        return made
    xs = sorted({float(c["cell"][keys[0]]) for c in cells})
    ys = sorted({float(c["cell"][keys[1]]) for c in cells})
    for name, label in (("success_rate", "success rate"), ("rms_p50", "RMS error p50 (m)")):
        grid = np.full((len(ys), len(xs)), np.nan)
        for c in cells:
            value = c["success_rate"] if name == "success_rate" else c["rms_m"]["p50"]
            if value is not None:
                i, j = ys.index(float(c["cell"][keys[1]])), xs.index(float(c["cell"][keys[0]]))
                grid[i, j] = value
        fig = _new_figure((6.0, 4.5))
        ax = fig.add_subplot()
        image = ax.imshow(grid, origin="lower", aspect="auto")
        ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
        ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
        ax.set(xlabel=keys[0], ylabel=keys[1], title=label)
        fig.colorbar(image, ax=ax)
        made.append(_save(fig, out_dir / f"heatmap_{name}.png"))
    return made


def sweep_report(out_dir: Path) -> tuple[str, list[Path]]:
    """Write ``summary.md``, ``cells.json`` and the plots; the Markdown and the plots."""
    cells = cell_statistics(read_rows(out_dir))
    text = markdown(cells)
    (out_dir / SUMMARY_FILE).write_text(text)
    (out_dir / CELLS_FILE).write_text(json.dumps(cells, indent=2) + "\n")
    return text, plots(out_dir, cells)
