"""The README's figures of the autopilot profiles, pinned per UAV: the flights of
tests/test_autopilot_flights.py (lockstep processes, bit-identical runs) must give them.

Tolerances as for the paper cases (tests/test_honest_figures.py): a settling time one
step off, an RMS or maximum error 0.1 % off, or a saturated fraction three steps off
fails.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import pytest

from formation.scenario import Scenario
from tests.test_honest_figures import ERROR_REL, Figures

PROFILE_FIGURES: dict[str, dict[int, Figures]] = {
    "case1-ardupilot": {
        1: (1.88, 0.0598339, 3.21249, 0.0),
        2: (3.4, 0.0649934, 3.60555, 0.0),
        3: (1.94, 0.0827, 3.60555, 0.0),
        4: (5.4, 0.149193, 2.91931, 0.0256667),
    },
    "case1-px4": {
        1: (4.66, 0.017278, 3.2268, 0.0),
        2: (3.28, 0.0446451, 3.60555, 0.0),
        3: (2.33, 0.0659257, 3.60555, 0.025),
        4: (6.62, 0.163437, 1.95293, 0.0606667),
    },
    "ardupilot-wedge": {
        1: (4.44, 0.0117278, 10.0, 0.0),
        2: (9.56, 0.796311, 14.2955, 0.0035),
        3: (9.08, 0.562164, 12.2474, 0.0),
        4: (16.08, 1.44548, 26.1149, 0.00166667),
    },
}
"""``formation run configs/NAME.yaml`` (lockstep, seed 0) per UAV: settling_time_s,
rms_error_last_10s_m, max_error_m, saturated_fraction, as ``metrics.json`` gives them."""


def assert_profile_figures(name: str, metrics: Mapping[str, Any], scenario: Scenario) -> None:
    """Each UAV's figures in ``metrics.json`` are the pinned ones of ``name``."""
    vehicles = {v["sysid"]: v for v in metrics["vehicles"]}
    assert sorted(vehicles) == sorted(PROFILE_FIGURES[name])
    steps = scenario.duration_s / scenario.dt_s
    for sysid, (settle_s, rms_m, max_m, saturated) in PROFILE_FIGURES[name].items():
        v, where = vehicles[sysid], f"{name} UAV {sysid}"
        assert v["settling_time_s"] == pytest.approx(settle_s, abs=1.1 * scenario.dt_s), where
        assert v["rms_error_last_10s_m"] == pytest.approx(rms_m, rel=ERROR_REL), where
        assert v["max_error_m"] == pytest.approx(max_m, rel=ERROR_REL), where
        assert v["saturated_fraction"] == pytest.approx(saturated, abs=3.5 / steps), where
