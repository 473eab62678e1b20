"""The simulated delay margin of case 1, on short in-memory flights."""

from __future__ import annotations

from pathlib import Path

import pytest

from formation.latency_budget_sim import delayed, followers_passing, simulated_margins
from formation.scenario import load_scenario

CASE1 = Path(__file__).resolve().parents[1] / "configs" / "case1.yaml"
SHORT_S = 10.0
"""Case 1's followers settle in about 2.5 s: 10 s shows settled or not."""


def test_the_added_delay_goes_on_the_followers_camera_and_downlink_only() -> None:
    scenario = load_scenario(CASE1)
    slow = delayed(scenario, 0.07, seed=5, duration_s=SHORT_S)
    assert slow.seed == 5 and slow.duration_s == SHORT_S
    leader, *followers = slow.vehicles
    assert leader.links.camera.delay_s == 0.0 and leader.links.downlink.delay_s == 0.0
    for v in followers:
        assert v.links.camera.delay_s == pytest.approx(0.07)
        assert v.links.downlink.delay_s == pytest.approx(0.07)
        assert v.links.uplink.delay_s == 0.0
    assert scenario.vehicles[1].links.camera.delay_s == 0.0  # the original is unchanged


def test_case1_settles_well_inside_the_margin_and_not_far_beyond_it() -> None:
    scenario = load_scenario(CASE1)
    inside = followers_passing(delayed(scenario, 0.1, seed=0, duration_s=SHORT_S))
    beyond = followers_passing(delayed(scenario, 0.5, seed=0, duration_s=SHORT_S))
    assert inside == {2: True, 3: True, 4: True}
    assert beyond == {2: False, 3: False, 4: False}


def test_the_simulated_margin_of_case1_is_reported_between_the_two() -> None:
    margins = simulated_margins(
        load_scenario(CASE1), seeds=[0], max_added_s=0.4, duration_s=SHORT_S, bisection_steps=3
    )
    assert [m.sysid for m in margins] == [2, 3, 4]
    for m in margins:
        assert m.first_failure_s is not None
        assert 0.1 <= m.margin_s < m.first_failure_s <= 0.4
    # UAV 4 follows UAV 3, whose own loop rings near its margin: it fails first.
    assert margins[2].margin_s <= margins[1].margin_s
