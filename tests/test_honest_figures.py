"""What the paper cases must reproduce, and checks of a run's inputs that can fail.

Lockstep runs are bit-identical, so each paper case's figures are pinned per
UAV (``assert_paper_figures``), not only bounded. The tolerances leave room for
last-digit differences of another numpy, BLAS or libm: moving every initial
position by 1e-9 m or 1e-6 m -- far more than a last digit -- changed no
settling time and no saturated fraction, and an RMS error by at most 1e-4
relative. An RMS or maximum error 0.1 % off fails, and so does a settling time
two steps off or a saturated fraction four steps off.

The applied input in ``truth.csv`` is clipped to Eq. (2) by the plant whatever
the companion commands, so its bound (``max_abs_accel_m_s2 <= 5``) holds by
construction. ``assert_inputs_as_commanded`` checks what can fail: the
companion's command before the clip (FORMATION_STATUS in the tlog), the input
applied against it, and the plant's clip counter against the steps it clipped.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from formation.run_records import StatusSeries, Truth
from formation.scenario import Scenario

Figures = tuple[float, float, float, float]
"""settling_time_s, rms_error_last_10s_m, max_error_m, saturated_fraction."""

PAPER_FIGURES: dict[str, dict[int, Figures]] = {
    "case1": {
        1: (2.29, 8.75387e-05, 3.20931, 0.00566667),
        2: (2.61, 0.0276804, 3.60555, 0.000333333),
        3: (2.47, 0.0262524, 3.60555, 0.004),
        4: (1.64, 0.0486431, 1.0, 0.000333333),
    },
    "case2": {
        1: (3.37, 0.000180009, 5.91784, 0.0116667),
        2: (1.71, 0.144789, 3.60555, 0.0766667),
        3: (1.73, 0.146185, 3.60555, 0.0763333),
        4: (0.01, 0.287451, 1.0, 0.0793333),
    },
    "case3": {
        1: (3.37, 0.000180009, 5.91784, 0.0116667),
        2: (1.76, 0.145187, 3.60555, 0.0733333),
        3: (1.8, 0.149318, 3.60555, 0.0666667),
        4: (0.01, 0.305537, 1.0, 0.111333),
        5: (0.0, 0.295317, 0.985135, 0.0973333),
        6: (2.01, 0.311462, 5.0, 0.0823333),
        7: (1.5, 0.436353, 2.23607, 0.122),
        8: (1.78, 0.4485, 2.82843, 0.110333),
    },
}
"""``formation run configs/caseN.yaml`` (lockstep, seed 0, the full 30 s) per UAV, as
``metrics.json`` gives them: the README's table."""

SETTLE_ABS_S = 0.011
"""One step of 0.01 s."""
ERROR_REL = 1e-3
SATURATED_ABS = 0.001
"""Three steps of 3000."""
F32_ROUND_TRIP_M_S2 = 2e-6
"""A command goes to the plant as float32 NED and is turned back into the velocity
frame there: it arrives a few 1e-7 from where it left."""


def assert_paper_figures(case: str, metrics: Mapping[str, Any]) -> None:
    """Each UAV's settling time, RMS error of the last 10 s, maximum error and
    saturated fraction are the pinned ones of ``case`` (a 30 s run)."""
    assert metrics["duration_s"] == 30.0, "the figures are those of the full 30 s"
    expected = PAPER_FIGURES[case]
    vehicles = {v["sysid"]: v for v in metrics["vehicles"]}
    assert sorted(vehicles) == sorted(expected)
    for sysid, (settle_s, rms_m, max_m, saturated) in expected.items():
        v, where = vehicles[sysid], f"{case} UAV {sysid}"
        assert v["settling_time_s"] == pytest.approx(settle_s, abs=SETTLE_ABS_S), where
        assert v["rms_error_last_10s_m"] == pytest.approx(rms_m, rel=ERROR_REL), where
        assert v["max_error_m"] == pytest.approx(max_m, rel=ERROR_REL), where
        assert v["saturated_fraction"] == pytest.approx(saturated, abs=SATURATED_ABS), where


def assert_inputs_as_commanded(
    scenario: Scenario,
    truth: Truth,
    statuses: Mapping[int, StatusSeries],
    counters: Mapping[str, Any],
) -> None:
    """Every UAV's companion commanded one input a step within its own saturation
    (Eq. 2), the plant applied that input, and it counted as clipped exactly the steps
    it clipped: a clip puts an axis exactly on its bound, where an input that was not
    clipped, a float32 round trip away from a command, never lands. Only what the
    companion commanded at its bound is clipped at all (by that round trip)."""
    for index, v in enumerate(scenario.vehicles):
        where = f"UAV {v.sysid}"
        a_max = np.asarray(scenario.limits(index).a_max_m_s2, dtype=np.float64)
        status, own = statuses[v.sysid], truth.vehicles[v.sysid]
        assert status.samples == own.samples > 0, where
        assert np.allclose(status.t_s, own.t_s, rtol=0, atol=1e-9), where
        commanded, applied = status.accel_cmd_m_s2, own.accel_m_s2
        assert np.all(np.abs(commanded) <= a_max), (where, np.max(np.abs(commanded), axis=0))
        gap = float(np.max(np.abs(applied - commanded)))
        assert gap < F32_ROUND_TRIP_M_S2, (where, gap)
        clipped_steps = int(np.sum(np.any(np.abs(applied) == a_max, axis=1)))
        assert counters["vehicles"][str(v.sysid)]["setpoints_clipped"] == clipped_steps, where
