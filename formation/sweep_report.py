"""``formation sweep-report DIR``: per grid cell of a sweep's results table, the success
rate (every UAV settles: below the threshold and staying there to the end), the
percentiles of the formation RMS error and of the settling time, the worst
saturation; ``summary.md`` (a Markdown table), ``cells.json``, and plots: a heatmap per
metric for a two-key grid, the RMS error against the value with its p10-p90 band
for a one-key grid (matplotlib: the ``analysis`` extra). A grid of two keys or more
also gets its robustness maps (``map_worst_rms.png``, ``map_settle.png``): the worst
follower's RMS error and the settling time (p90 over the seeds) as heatmaps over the
first two keys, one panel per value of the others, each cell annotated with its value
and its success rate.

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
        worst = [float(r["worst_rms_m"]) for r in ok if r.get("worst_rms_m") is not None]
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
                "worst_rms_m": {
                    "p50": _percentile(worst, 50),
                    "p90": _percentile(worst, 90),
                    "max": max(worst) if worst else None,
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
    head += ["worst UAV RMS p90 m"]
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
            _f(c.get("worst_rms_m", {}).get("p90"), 4),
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


def plots(out_dir: Path, cells: Sequence[dict[str, Any]], order: Sequence[str] = ()) -> list[Path]:
    """Line plot (one key) or heatmaps (two keys) of numeric cells, and the robustness
    maps of two keys or more."""
    from formation.extras import available

    keys = list(cells[0]["cell"]) if cells else []
    if not available("matplotlib") or not keys:
        return []
    made = maps(out_dir, cells, order) if len(keys) >= 2 else []
    if len(keys) > 2 or any(_number(c["cell"][k]) is None for c in cells for k in keys):
        return made
    from formation.plots import _new_figure, _save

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


def _label(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, dict):
        return ",".join(f"{k}={v}" for k, v in value.items())
    return f"{value:g}" if _number(value) is not None else str(value)


def _worst_rms_p90(cell: dict[str, Any]) -> float | None:
    value: float | None = cell.get("worst_rms_m", {}).get("p90")
    return value


def _settle_p90(cell: dict[str, Any]) -> float | None:
    value: float | None = cell["settle_s"]["p90"]
    return value


def maps(out_dir: Path, cells: Sequence[dict[str, Any]], order: Sequence[str] = ()) -> list[Path]:
    """The robustness maps: p90 of the worst follower's RMS and of the settling time per
    cell, over the first two keys (in ``order``, the sweep's, where it names them), a
    panel per combination of the others."""
    from formation.plots import _new_figure, _save

    rank = {k: i for i, k in enumerate(order)}
    keys = sorted(cells[0]["cell"], key=lambda k: (rank.get(k, len(rank)), k))
    values = {
        k: list(dict.fromkeys(json.dumps(c["cell"][k], sort_keys=True) for c in cells))
        for k in keys
    }
    x_key, y_key, rest = keys[0], keys[1], keys[2:]
    panels = list(
        dict.fromkeys(tuple(json.dumps(c["cell"][k], sort_keys=True) for k in rest) for c in cells)
    )
    by_cell = {tuple(json.dumps(c["cell"][k], sort_keys=True) for k in keys): c for c in cells}
    made = []
    for name, title, pick in (
        (
            "worst_rms",
            "worst follower's RMS error, last 10 s (m), p90 over seeds",
            _worst_rms_p90,
        ),
        (
            "settle",
            "settling time (s), p90 over seeds (blank: never)",
            _settle_p90,
        ),
    ):
        picked = [v for c in cells if (v := pick(c)) is not None]
        vmin, vmax = (min(picked), max(picked)) if picked else (None, None)
        columns = min(3, len(panels))
        rows = -(-len(panels) // columns)
        fig = _new_figure((4.2 * columns, 3.4 * rows + 0.6))
        for p, panel in enumerate(panels):
            ax = fig.add_subplot(rows, columns, p + 1)
            xs, ys = values[x_key], values[y_key]
            grid = np.full((len(ys), len(xs)), np.nan)
            for i, y in enumerate(ys):
                for j, x in enumerate(xs):
                    cell = by_cell.get((x, y, *panel))
                    value = None if cell is None else pick(cell)
                    if value is not None:
                        grid[i, j] = value
                    if cell is not None:
                        rate = cell["success_rate"]
                        text = "-" if value is None else f"{value:.2f}"
                        text += "" if rate is None else f"\n{100 * rate:.0f}%"
                        ax.text(j, i, text, ha="center", va="center", fontsize=7)
            image = ax.imshow(
                grid, origin="lower", aspect="auto", cmap="viridis_r", vmin=vmin, vmax=vmax
            )
            ax.set_xticks(range(len(xs)), [_label(json.loads(x)) for x in xs], fontsize=7)
            ax.set_yticks(range(len(ys)), [_label(json.loads(y)) for y in ys], fontsize=7)
            ax.set_xlabel(x_key, fontsize=7)
            ax.set_ylabel(y_key, fontsize=7)
            here = ", ".join(
                f"{k}={_label(json.loads(v))}" for k, v in zip(rest, panel, strict=True)
            )
            ax.set_title(here or title, fontsize=7)
            fig.colorbar(image, ax=ax)
        fig.suptitle(title + "; % = success rate", fontsize=9)
        made.append(_save(fig, out_dir / f"map_{name}.png"))
    return made


def sweep_report(out_dir: Path) -> tuple[str, list[Path]]:
    """Write ``summary.md``, ``cells.json`` and the plots; the Markdown and the plots."""
    cells = cell_statistics(read_rows(out_dir))
    text = markdown(cells)
    (out_dir / SUMMARY_FILE).write_text(text)
    (out_dir / CELLS_FILE).write_text(json.dumps(cells, indent=2) + "\n")
    return text, plots(out_dir, cells, _axes_order(out_dir))


def _axes_order(out_dir: Path) -> list[str]:
    """The sweep's keys in the order it was given them (its ``sweep.json``), if known."""
    try:
        spec = json.loads((out_dir / "sweep.json").read_text())
        return list(spec.get("settings", {}))
    except (OSError, ValueError, AttributeError):
        return []
