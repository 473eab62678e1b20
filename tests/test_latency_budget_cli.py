"""``formation latency-budget``: its outputs, and bad input refused with one line, exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from formation.cli import main
from tests.support.scenarios import scenario_dict, write_scenario

CASE1 = Path(__file__).resolve().parents[1] / "configs" / "case1.yaml"


def test_an_unknown_scenario_file_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nope.yaml"
    assert main(["latency-budget", str(missing), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err == f"formation latency-budget: {missing}: no such file\n"
    assert not (tmp_path / "out").exists()


def test_a_scenario_without_followers_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = scenario_dict("case1")
    data["vehicles"] = [data["vehicles"][0]]  # the leader alone
    path = write_scenario(tmp_path, data)
    assert main(["latency-budget", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "no followers" in err and str(path) in err
    assert not (tmp_path / "out").exists()


def test_case1_budget_writes_the_table_json_and_plot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "budget"
    argv = ["latency-budget", str(CASE1), "--out", str(out), "--duration", "8"]
    argv += ["--seeds", "1", "--bisection-steps", "2", "--max-delay", "0.4"]
    assert main(argv) == 0
    table = capsys.readouterr().out
    assert "exact (linear)" in table and "LMI bound" in table
    result = json.loads((out / "latency_budget.json").read_text())
    assert (out / "latency_budget.png").stat().st_size > 10_000
    assert [f["sysid"] for f in result["followers"]] == [2, 3, 4]
    for f in result["followers"]:
        assert 0.0 < f["lmi_extra_s"] <= f["exact_extra_s"]
        assert f["exact_extra_s"] == pytest.approx(f["exact_loop_margin_s"] - 0.005)
        assert f["simulated_extra_s"] is not None
        assert f["simulated_extra_s"] < f["simulated_first_failure_s"] <= 0.4
    assert result["simulation"]["seeds"] == [0]
    sweep = result["outer_gain_sweep"]
    assert len(sweep) == 9
    for s in sweep:
        assert s["lmi_extra_s"] <= s["exact_extra_s"]
    # a larger outer gain leaves less delay margin
    assert sweep[-1]["exact_extra_s"] < sweep[0]["exact_extra_s"]


def test_json_goes_to_stdout_with_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["latency-budget", str(CASE1), "--out", str(tmp_path), "--json", "--no-simulation"]
    assert main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads((tmp_path / "latency_budget.json").read_text())
    assert printed["simulation"] is None
    assert all(f["simulated_extra_s"] is None for f in printed["followers"])
