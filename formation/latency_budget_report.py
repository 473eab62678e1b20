"""The latency budget's outputs: the table, ``latency_budget.json`` and the plot.

The plot is the extra delay each linear method allows against the outer gain a
(scaled on all axes, rho fixed), with the scenario's own a and the simulated
margins of its followers marked; built on matplotlib's ``Figure`` with an Agg
canvas, as formation/plots.py.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from formation.latency_budget import SimulationSettings, budget, default_out, load

JSON_FILE = "latency_budget.json"
PLOT_FILE = "latency_budget.png"
SWEEP_FACTORS = tuple(float(f) for f in np.geomspace(0.25, 4.0, 9))
"""The outer gain a of the plot's curves, relative to the scenario's."""


def _ms(value: float | None) -> str:
    if value is None:
        return "-"
    if value == float("inf"):
        return "inf"
    return f"{1000.0 * value:.0f}"


def format_table(result: Mapping[str, Any]) -> str:
    """The budget as text: one line per follower, extra delays in ms."""
    lines = [
        f"latency budget of {result['scenario']}: extra delay each follower loop tolerates "
        "(ms, on top of its own)",
        "  UAV  ref  own loop  exact (linear)  LMI bound  simulated  first failure"
        "  worst K, lambda",
    ]
    for f in result["followers"]:
        lines.append(
            f"  {f['sysid']:>3}  {f['reference_sysid']:>3}  {_ms(f['base_loop_delay_s']):>8}"
            f"  {_ms(f['exact_extra_s']):>14}  {_ms(f['lmi_extra_s']):>9}"
            f"  {_ms(f['simulated_extra_s']):>9}  {_ms(f['simulated_first_failure_s']):>13}"
            f"  {f['worst_outer_gain_per_s']:.3g}, {f['worst_inner_rate_per_s']:.3g} 1/s"
        )
    sim = result["simulation"]
    if sim is not None:
        lines.append(
            f"simulated: + delay_s on each follower's {' and '.join(sim['delayed_channels'])}, "
            f"seeds {sim['seeds']}, {sim['duration_s']:g} s, settle below "
            f"{sim['settle_threshold_m']:g} m, bisection up to {_ms(sim['max_added_s'])} ms"
        )
    lines.append(f"LMI: {result['lmi']}")
    return "\n".join(lines)


def write_plot(result: Mapping[str, Any], path: Path) -> Path:
    fig = Figure(figsize=(8.0, 5.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    a0 = result["outer_a_m_s"][0]
    sweep = result["outer_gain_sweep"]
    a = [a0 * s["a_factor"] for s in sweep]
    ax.plot(a, [1000 * s["exact_extra_s"] for s in sweep], "o-", label="exact (linear model)")
    ax.plot(a, [1000 * s["lmi_extra_s"] for s in sweep], "s--", label="LMI bound (sufficient)")
    simulated = [f for f in result["followers"] if f["simulated_extra_s"] is not None]
    if simulated:
        ax.plot(
            [a0] * len(simulated),
            [1000 * f["simulated_extra_s"] for f in simulated],
            "k^",
            label="simulated (followers, scenario's a)",
        )
    ax.axvline(a0, color="grey", linewidth=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("outer gain a (m/s), rho fixed")
    ax.set_ylabel("extra loop delay tolerated (ms)")
    ax.set_title(f"{result['scenario']}: delay margin against the outer gain")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.savefig(path)
    return path


def _finite(value: Any) -> Any:
    """JSON has no infinity: a margin no delay reaches is written as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def run_latency_budget(
    scenario_path: Path,
    out: Path | None,
    as_json: bool,
    simulation: SimulationSettings | None,
) -> int:
    """The command: compute, write the JSON and the plot into ``out``, print."""
    scenario = load(scenario_path)
    out_dir = out or default_out(scenario)

    def progress(line: str) -> None:
        print(f"formation latency-budget: {line}", file=sys.stderr)

    result = budget(scenario, simulation, SWEEP_FACTORS, progress)
    out_dir.mkdir(parents=True, exist_ok=True)
    text = json.dumps(_finite(result), indent=2, allow_nan=False)
    (out_dir / JSON_FILE).write_text(text + "\n", encoding="utf-8")
    write_plot(result, out_dir / PLOT_FILE)
    print(text if as_json else format_table(result))
    if not as_json:
        print(f"written: {out_dir / JSON_FILE}, {out_dir / PLOT_FILE}")
    return 0
