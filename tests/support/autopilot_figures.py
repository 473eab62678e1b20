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
        1: (1.89, 0.0597487, 3.21249, 0.0),
        2: (3.17, 0.0867118, 3.60555, 0.0),
        3: (1.98, 0.0997069, 3.60964, 0.00566667),
        4: (6.07, 0.202262, 4.22478, 0.0363333),
    },
    "case1-px4": {
        1: (4.66, 0.0173285, 3.22683, 0.0),
        2: (2.45, 0.0939471, 3.60555, 0.0),
        3: (5.89, 0.121105, 3.61761, 0.0276667),
        4: (6.48, 0.214557, 1.86955, 0.0616667),
    },
    "ardupilot-wedge": {
        1: (4.44, 0.0117278, 10.0, 0.0),
        2: (10.32, 0.781882, 17.2333, 0.003),
        3: (9.02, 0.559242, 12.2474, 0.0),
        4: (12.9, 1.44432, 29.5484, 0.000666667),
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
