"""``formation tune``: Optuna over training seeds, resumed from its SQLite study, the
best gains on held-out seeds and as a loadable scenario."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from formation.config_loading import ConfigError
from formation.scenario import load_scenario
from formation.tune import FAILED_SCORE_M, parse_param, score
from tests.support.processes import FORMATION
from tests.support.scenarios import CONFIGS


def test_params_and_the_objective() -> None:
    p = parse_param("controller.outer.a=0.5:3")
    assert (p.key, p.low, p.high) == ("controller.outer.a", 0.5, 3.0)
    for bad in ("controller.outer.a=3:1", "controller.outer.a=1", "=1:2", "a..b=1:2", "x=a:b"):
        with pytest.raises(ConfigError, match="--param"):
            parse_param(bad)
    ok = {"status": "ok", "success": True, "formation_rms_m": 0.2, "max_saturation_pct": 5.0,
          "max_chatter_m_s2": 0.4}  # fmt: skip
    assert score(ok) == pytest.approx(0.2 + 0.01 * 5.0 + 0.05 * 0.4)
    assert score({**ok, "success": False}) == FAILED_SCORE_M
    assert score({**ok, "status": "error"}) == FAILED_SCORE_M


def tune(out: Path, trials: int, holdout: str = "2:3") -> subprocess.CompletedProcess[str]:
    args = [*FORMATION, "tune", str(CONFIGS / "case1.yaml"), "--param",
            "controller.outer.a=0.8:2.5", "--trials", str(trials), "--seeds", "0:2",
            "--holdout", holdout, "--workers", "2", "--duration", "8",
            "--out", str(out)]  # fmt: skip
    return subprocess.run(args, capture_output=True, text=True, timeout=300, check=False)


def test_tune_runs_resumes_and_writes_a_loadable_scenario(tmp_path: Path) -> None:
    out = tmp_path / "tune"
    first = tune(out, 2)
    assert first.returncode == 0, first.stdout + first.stderr
    assert "0 trials done" in first.stderr and "2 to go" in first.stderr
    again = tune(out, 3)  # the study resumes: one more trial
    assert again.returncode == 0, again.stdout + again.stderr
    assert "2 trials done" in again.stderr and "1 to go" in again.stderr
    result = json.loads((out / "tune.json").read_text())
    assert result["trials"] == 3
    lines = (first.stderr + again.stderr).splitlines()
    trials = [line for line in lines if line.strip().startswith("trial ")]
    proposed = [line.split(":", 1)[1].split("->")[0].strip() for line in trials]
    assert len(proposed) == 3 and len(set(proposed)) == 3, proposed  # resumed, not repeated
    best = result["best_params"]["controller.outer.a"]
    assert 0.8 <= best <= 2.5
    assert result["scenario_params"] == {"controller.outer.a": [1.5, 1.5, 1.5]}
    for key in ("holdout_value_tuned", "holdout_value_scenario", "best_training_value"):
        assert 0.0 < result[key] < FAILED_SCORE_M, result
    tuned = load_scenario(out / "tuned.yaml")
    assert tuned.controller.outer.a == (best, best, best)
    source = load_scenario(CONFIGS / "case1.yaml")
    assert tuned.model_dump(exclude={"controller", "name"}) == source.model_dump(
        exclude={"controller", "name"}
    )
    other = subprocess.run(
        [*FORMATION, "tune", str(CONFIGS / "case1.yaml"), "--param", "controller.outer.a=1:2",
         "--trials", "4", "--seeds", "0:2", "--holdout", "2:3", "--out", str(out)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert other.returncode == 2 and "holds another tuning study" in other.stderr, other.stderr
    overlap = tune(tmp_path / "other", 1, holdout="1:3")
    assert overlap.returncode == 2
    assert (
        overlap.stderr.strip()
        .splitlines()[-1]
        .endswith("--holdout: held-out seeds must not be training seeds (--seeds)")
    )
