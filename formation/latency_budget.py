"""``formation latency-budget``: how much extra delay each follower loop tolerates, three ways.

* exact: the delay margin of the linearised loop (formation/latency_budget_model.py,
  formation/latency_budget_exact.py);
* LMI: a sufficient bound from a Lyapunov-Krasovskii LMI
  (formation/latency_budget_lmi.py);
* simulated: bisection on in-memory formations (formation/latency_budget_sim.py).

Each is given as the delay the loop tolerates on top of the one it already has
(``base_loop_delay_s``). The linear figures are the worst over the follower's
(outer axis, inner channel) gain pairs. This module combines them into one
plain-JSON result; formation/latency_budget_report.py prints and plots it.
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from formation.config_loading import ConfigError
from formation.latency_budget_exact import exact_margin_s
from formation.latency_budget_lmi import lmi_bound_s
from formation.latency_budget_model import FollowerLoop, LoopGains, delay_system, follower_loops
from formation.latency_budget_sim import DELAYED_CHANNELS, simulated_margins
from formation.scenario import Scenario, load_scenario

LMI_NAME = (
    "Jensen-inequality Lyapunov-Krasovskii LMI for x' = A x + A_d x(t - h) "
    "(Fridman 2014, European Journal of Control 20, Section 3; Gu, Kharitonov, Chen 2003)"
)
DEFAULT_SEEDS = 3
DEFAULT_BISECTION_STEPS = 6
SIMULATION_SPAN = 2.0
"""By default the simulated bisection searches up to this times the exact extra margin."""


@dataclass(frozen=True)
class SimulationSettings:
    seeds: int = DEFAULT_SEEDS
    """How many seeds (the scenario's and the next ones)."""
    duration_s: float | None = None
    """None: the scenario's."""
    bisection_steps: int = DEFAULT_BISECTION_STEPS
    max_added_s: float | None = None
    """None: ``SIMULATION_SPAN`` times the largest exact extra margin."""


def linear_margins(gains: Sequence[LoopGains]) -> dict[str, Any]:
    """The worst exact margin and LMI bound (loop delays, s) over the gain pairs."""
    exact = [(exact_margin_s(delay_system(g)), g) for g in gains]
    worst_exact, worst = min(exact, key=lambda e: e[0])
    lmi = min(
        lmi_bound_s(delay_system(g), first_try_s=h if 0.0 < h < math.inf else 0.01)
        for h, g in exact
    )
    return {
        "exact_loop_margin_s": worst_exact,
        "lmi_loop_bound_s": lmi,
        "worst_outer_gain_per_s": worst.outer_gain_per_s,
        "worst_inner_rate_per_s": worst.inner_rate_per_s,
    }


def scaled_outer(gains: Sequence[LoopGains], factor: float) -> list[LoopGains]:
    """The gain pairs with the outer gain a (so K = a rho) scaled by ``factor``."""
    return [replace(g, outer_gain_per_s=g.outer_gain_per_s * factor) for g in gains]


def _extra(loop_s: float, base_s: float) -> float:
    return max(0.0, loop_s - base_s)


def budget(
    scenario: Scenario,
    simulation: SimulationSettings | None = SimulationSettings(),
    sweep_factors: Sequence[float] = (),
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The latency budget of every follower of ``scenario`` (``simulation`` None: the
    linear figures only); ``sweep_factors``: also the linear margins with the outer
    gain a scaled by each factor (the plot's curve)."""
    loops = follower_loops(scenario)
    if not loops:
        raise ConfigError(f"{scenario.name}: no followers: there is no follower loop to budget")
    linear = {loop.sysid: linear_margins(loop.axis_gains) for loop in loops}
    followers = [_follower_entry(loop, linear[loop.sysid]) for loop in loops]
    out: dict[str, Any] = {
        "scenario": scenario.name,
        "dt_s": scenario.dt_s,
        "outer_a_m_s": list(scenario.controller.outer.a),
        "outer_rho_per_m": list(scenario.controller.outer.rho),
        "lmi": LMI_NAME,
        "followers": followers,
        "simulation": None,
        "outer_gain_sweep": [],
    }
    if simulation is not None:
        top = simulation.max_added_s
        if top is None:
            top = SIMULATION_SPAN * max(f["exact_extra_s"] for f in followers)
            top = max(top, 10 * scenario.dt_s)
        seeds = [scenario.seed + i for i in range(simulation.seeds)]
        sims = simulated_margins(
            scenario, seeds, top, simulation.duration_s, simulation.bisection_steps, progress
        )
        for entry, sim in zip(followers, sims, strict=True):
            entry["simulated_extra_s"] = sim.margin_s
            entry["simulated_first_failure_s"] = sim.first_failure_s
        out["simulation"] = {
            "seeds": seeds,
            "duration_s": simulation.duration_s or scenario.duration_s,
            "delayed_channels": list(DELAYED_CHANNELS),
            "bisection_steps": simulation.bisection_steps,
            "max_added_s": top,
            "settle_threshold_m": scenario.metrics.settle_threshold_m,
        }
    if sweep_factors:
        first = loops[0]
        for factor in sweep_factors:
            m = linear_margins(scaled_outer(first.axis_gains, factor))
            out["outer_gain_sweep"].append(
                {
                    "a_factor": factor,
                    "exact_extra_s": _extra(m["exact_loop_margin_s"], first.base_loop_delay_s),
                    "lmi_extra_s": _extra(m["lmi_loop_bound_s"], first.base_loop_delay_s),
                }
            )
    return out


def _follower_entry(loop: FollowerLoop, linear: dict[str, Any]) -> dict[str, Any]:
    base = loop.base_loop_delay_s
    return {
        "sysid": loop.sysid,
        "reference_sysid": loop.reference_sysid,
        "base_loop_delay_s": base,
        "reference_delay_s": loop.reference_delay_s,
        **linear,
        "exact_extra_s": _extra(linear["exact_loop_margin_s"], base),
        "lmi_extra_s": _extra(linear["lmi_loop_bound_s"], base),
        "simulated_extra_s": None,
        "simulated_first_failure_s": None,
    }


def default_out(scenario: Scenario, now: dt.datetime | None = None) -> Path:
    stamp = (now or dt.datetime.now(dt.UTC)).strftime("%Y%m%dT%H%M%SZ")
    return Path("runs") / f"latency-budget-{scenario.name}-{stamp}"


def load(path: Path) -> Scenario:
    """The scenario, refused with one line if it has no follower."""
    scenario = load_scenario(path)
    if not any(v.role == "follower" for v in scenario.vehicles):
        raise ConfigError(f"{path}: no followers: there is no follower loop to budget")
    return scenario
