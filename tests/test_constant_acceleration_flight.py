"""Issue 12's "done when" for case 3: ``formation run configs/case3-ca.yaml`` over
processes (lockstep, its own free ports), every follower against the issue's bounds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.support.formation_run import run_to_end
from tests.support.scenarios import scenario_dict
from tests.test_autopilot_flights import in_memory_truth

pytestmark = pytest.mark.processes


@pytest.fixture(scope="module")
def case3_ca(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, Any]]]:
    tmp = tmp_path_factory.mktemp("case3-ca")
    out, code, output = run_to_end(tmp, scenario_dict("case3-ca"), "case3-ca", "--no-plots")
    assert code == 0, output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["settle_threshold_m"] == 1.0
    followers = [v for v in metrics["vehicles"] if v["role"] == "follower"]
    assert len(followers) == 7
    return out, followers


def test_case3_ca_holds_every_follower_closely_and_smoothly(
    case3_ca: tuple[Path, list[dict[str, Any]]],
) -> None:
    out, followers = case3_ca
    for v in followers:
        assert v["rms_error_last_10s_m"] <= 0.15, v
        assert v["settling_time_s"] is not None and v["settling_time_s"] <= 6.0, v
        assert v["input_chatter_m_s2"] <= 0.25, v
    assert (out / "truth.csv").read_bytes() == in_memory_truth(out)  # deterministic


def test_case3_ca_saturates_at_most_two_percent_of_follower_inputs(
    case3_ca: tuple[Path, list[dict[str, Any]]],
) -> None:
    """The command filter keeps each reference within what its input can fly and its
    noise out of the surfaces (README, Beyond the paper): without it
    (``command_filter: null``, the same gains) 2.1-4.8 % of the followers' inputs
    saturate."""
    _, followers = case3_ca
    for v in followers:
        assert v["saturated_fraction"] <= 0.02, v
