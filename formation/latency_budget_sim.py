"""The simulated delay margin: bisection on in-memory lockstep formations.

The added delay goes on every follower's camera channel and downlink (the link
impairment's ``delay_s``, sitl_plant/impairment.py): everything its companion
hears -- the camera's images and its own telemetry -- arrives that much later,
and so does the setpoint it answers with. Its own-state loop is then longer by
the added delay (what the linear model's h counts), and the images stay in step
with the telemetry they are interpolated against. The leader is not delayed
(its loop is the same controller on the desired path). Deliveries fall on the
plant's steps, so the delay is bisected in whole steps.

A follower passes a run when it settles (``formation.metrics.settling_time_s``
with the scenario's threshold: below it from some time to the end) and stays
bounded (every error finite and at most ``BOUND_FACTOR`` times the larger of its
initial error and the threshold); it passes a delay when it passes the runs of
every seed. Its margin is the largest delay it passes below the first it fails
(pass/fail is taken to be monotone in the delay: the bisection assumes it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from formation.inmemory import InMemoryFormation
from formation.metrics import position_errors, settling_time_s
from formation.run_records import truth_from_rows
from formation.scenario import Scenario

DELAYED_CHANNELS = ("camera", "downlink")
BOUND_FACTOR = 2.0
"""A follower whose error exceeds this times max(initial error, threshold) diverged."""


@dataclass(frozen=True)
class SimulatedMargin:
    """One follower's simulated margin."""

    sysid: int
    margin_s: float
    """Largest added delay it passed, s (a whole number of steps)."""
    first_failure_s: float | None
    """Smallest added delay it failed, s; None: it passed the largest tried."""


def delayed(scenario: Scenario, added_s: float, seed: int, duration_s: float) -> Scenario:
    """The scenario with ``added_s`` more ``delay_s`` on each follower's delayed channels."""
    vehicles = []
    for v in scenario.vehicles:
        if v.role == "follower" and added_s > 0.0:
            links = v.links.model_copy(
                update={
                    name: getattr(v.links, name).model_copy(
                        update={"delay_s": getattr(v.links, name).delay_s + added_s}
                    )
                    for name in DELAYED_CHANNELS
                }
            )
            v = v.model_copy(update={"links": links})  # noqa: PLW2901
        vehicles.append(v)
    return scenario.model_copy(
        update={"vehicles": tuple(vehicles), "seed": seed, "duration_s": duration_s}
    )


def followers_passing(scenario: Scenario) -> dict[int, bool]:
    """Fly the scenario in memory; which followers settle and stay bounded."""
    formation = InMemoryFormation.from_scenario(scenario)
    formation.run()
    errors = position_errors(scenario, truth_from_rows(formation.plant.truth_rows))
    threshold = scenario.metrics.settle_threshold_m
    out = {}
    for v in scenario.vehicles:
        if v.role != "follower":
            continue
        error = errors[v.sysid].error_m
        if len(error) == 0 or not np.all(np.isfinite(error)):
            out[v.sysid] = False
            continue
        bound = BOUND_FACTOR * max(float(error[0]), threshold)
        settled = settling_time_s(errors[v.sysid].t_s, error, threshold) is not None
        out[v.sysid] = settled and float(np.max(error)) <= bound
    return out


def simulated_margins(
    scenario: Scenario,
    seeds: Sequence[int],
    max_added_s: float,
    duration_s: float | None = None,
    bisection_steps: int = 8,
    progress: Callable[[str], None] | None = None,
) -> list[SimulatedMargin]:
    """Each follower's simulated margin, between 0 and ``max_added_s``."""
    dt = scenario.dt_s
    duration = scenario.duration_s if duration_s is None else duration_s
    cache: dict[int, dict[int, bool]] = {}

    def passing(steps: int) -> dict[int, bool]:
        if steps not in cache:
            results = [
                followers_passing(delayed(scenario, steps * dt, seed, duration)) for seed in seeds
            ]
            cache[steps] = {k: all(r[k] for r in results) for k in results[0]}
            if progress is not None:
                failed = sorted(k for k, ok in cache[steps].items() if not ok)
                progress(f"added {steps * dt:.3f} s: failed {failed or 'none'}")
        return cache[steps]

    top = max(1, math.ceil(max_added_s / dt - 1e-9))
    out = []
    for sysid in passing(0):
        if not passing(0)[sysid]:
            out.append(SimulatedMargin(sysid, 0.0, 0.0))
            continue
        if passing(top)[sysid]:
            out.append(SimulatedMargin(sysid, top * dt, None))
            continue
        lo, hi = 0, top
        for _ in range(bisection_steps):
            if hi - lo <= 1:
                break
            mid = (lo + hi) // 2
            if passing(mid)[sysid]:
                lo = mid
            else:
                hi = mid
        out.append(SimulatedMargin(sysid, lo * dt, hi * dt))
    return out
