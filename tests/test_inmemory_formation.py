"""The plant core and the companion cores closed in memory: the case-1 formation without sockets."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from formation.inmemory import InMemoryFormation
from formation.metrics import compute_metrics
from formation.run_records import statuses_from_tlog, truth_from_rows
from formation.scenario import load_scenario
from sitl_plant.core import TRUTH_COLUMNS
from sitl_plant.records import format_truth_row
from tests.support.processes import FORMATION
from tests.support.scenarios import scenario_dict, write_scenario
from tests.test_honest_figures import assert_inputs_as_commanded, assert_paper_figures

CASE1 = Path(__file__).resolve().parents[1] / "configs" / "case1.yaml"


def truth_text(formation: InMemoryFormation) -> str:
    rows = "".join(format_truth_row(r) for r in formation.plant.truth_rows)
    return ",".join(TRUTH_COLUMNS) + "\n" + rows


def test_case1_reaches_its_formation_in_memory() -> None:
    scenario = load_scenario(CASE1)
    formation = InMemoryFormation.from_scenario(scenario)
    formation.run()
    truth = truth_from_rows(formation.plant.truth_rows)
    statuses = statuses_from_tlog(b"".join(formation.plant.tlog))
    counters = formation.plant.counters_dict()
    metrics = compute_metrics(scenario, truth, statuses, counters, {}, mode="lockstep")
    for v in metrics["vehicles"]:
        assert v["settling_time_s"] is not None and v["settling_time_s"] <= 6.0, v
        assert v["rms_error_last_10s_m"] < 0.15, v
        assert v["status_samples"] == 3000, v
    assert_paper_figures("case1", metrics)
    assert_inputs_as_commanded(scenario, truth, statuses, counters)
    leader = metrics["vehicles"][0]
    assert leader["role"] == "leader"
    assert leader["final_error_m"] < 0.01


@pytest.mark.processes
def test_the_networked_lockstep_run_is_the_in_memory_run_byte_for_byte(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, scenario_dict("case1", duration_s=3.0))
    out = tmp_path / "net"
    subprocess.run(
        [*FORMATION, "run", str(path), "--out", str(out), "--no-plots"],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    formation = InMemoryFormation.from_scenario(load_scenario(out / "scenario.yaml"))
    formation.run()
    assert (out / "truth.csv").read_text() == truth_text(formation)
