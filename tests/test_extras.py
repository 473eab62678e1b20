"""Without the analysis extra (a companion computer, the docker image): plots are
skipped with a note, latency-budget refuses in one line; the rest needs none of it."""

from __future__ import annotations

import subprocess
import sys

import pytest

from formation import extras
from formation.cli import main
from tests.support.scenarios import CONFIGS


def test_latency_budget_without_cvxpy_is_one_line_and_exit_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(extras, "available", lambda module: module != "cvxpy")
    assert main(["latency-budget", str(CONFIGS / "case1.yaml"), "--no-simulation"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "formation latency-budget: formation latency-budget needs cvxpy, not installed "
        "here: pip install 'formation-sitl[analysis]'"
    ]


def test_the_plant_and_a_companion_import_no_analysis_package() -> None:
    code = (
        "import sys, formation.cli, sitl_plant.runner, companion.runner, formation.run\n"
        "extras = ('matplotlib', 'cvxpy', 'clarabel', 'distributed', 'pyarrow', 'optuna')\n"
        "heavy = sorted(m for m in extras if m in sys.modules)\n"
        "print(heavy)"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert done.stdout.strip() == "[]"
