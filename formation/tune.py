"""``formation tune``: gains tuned with Optuna (TPE), each trial flown over the training
seeds on Dask workers, the best gains then flown on held-out seeds beside the
scenario's own.

* ``--param KEY=LOW:HIGH``: a scenario key path and its range (floats, sampled
  uniformly by TPE). Where the scenario's value at ``KEY`` is a list (``controller.
  outer.a`` is one gain per axis), one value is tuned and given to every element.
* **Objective** (lower is better), per run: the formation RMS error over the last
  10 s (m) + ``SATURATION_PENALTY_M`` per percent of follower inputs saturated (the
  worst follower) + ``CHATTER_PENALTY_M_PER_M_S2`` times the worst follower's input
  chatter (m/s^2); a run in which some UAV never settles, or that fails, scores
  ``FAILED_SCORE_M``. The trial's value is the mean over the training seeds.
* The study lives in ``study.db`` (SQLite) in the output folder: a tune started
  again with the same folder goes on from its finished trials (``--trials`` is the
  total).
* The result: ``tuned.yaml`` (``base:`` the scenario, plus the tuned keys: loadable as
  it is) and ``tune.json`` (best value and gains, the held-out comparison).
"""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import yaml

from formation.config_loading import ConfigError, validate
from formation.scenario import Scenario, load_scenario_mapping
from formation.sweep import dask_client
from formation.sweep_grid import apply, run_id
from formation.sweep_worker import run_one

SATURATION_PENALTY_M = 0.01
"""Objective metres per percent of saturated follower inputs."""
CHATTER_PENALTY_M_PER_M_S2 = 0.05
"""Objective metres per m/s^2 of input chatter."""
FAILED_SCORE_M = 10.0
"""The score of a run in which a UAV never settles, or that fails."""
STUDY_FILE = "study.db"
TUNED_FILE = "tuned.yaml"
RESULT_FILE = "tune.json"


@dataclass(frozen=True)
class Param:
    key: str
    low: float
    high: float


def parse_param(text: str) -> Param:
    key, sep, bounds = text.partition("=")
    low_text, colon, high_text = bounds.partition(":")
    try:
        if not sep or not colon or not key.strip():
            raise ValueError
        low, high = float(low_text), float(high_text)
    except ValueError:
        raise ConfigError(f"--param {text}: expected KEY=LOW:HIGH (numbers)") from None
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ConfigError(f"--param {text}: expected LOW < HIGH")
    try:
        apply({}, key.strip(), 0.0)  # a well-formed key path
    except ConfigError:
        raise ConfigError(f"--param {text}: {key.strip()!r} is not a key path (a.b[1].c)") from None
    return Param(key.strip(), low, high)


def score(row: dict[str, Any]) -> float:
    """A run's objective value (see the module's docstring)."""
    if row.get("status") != "ok" or not row.get("success") or row.get("formation_rms_m") is None:
        return FAILED_SCORE_M
    value = float(row["formation_rms_m"])
    value += SATURATION_PENALTY_M * float(row.get("max_saturation_pct") or 0.0)
    value += CHATTER_PENALTY_M_PER_M_S2 * float(row.get("max_chatter_m_s2") or 0.0)
    return value


def _current(data: dict[str, Any], key: str) -> Any:
    """The scenario's value at ``key`` as validated (defaults included), or None."""
    node: Any = validate(Scenario, data, "scenario").model_dump()
    for part in key.replace("]", "").replace("[", ".").split("."):
        if isinstance(node, list | tuple) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            return None
    return node


def with_gains(data: dict[str, Any], gains: dict[str, float]) -> dict[str, Any]:
    out = data
    for key, value in gains.items():
        now = _current(data, key)
        out = apply(out, key, [value] * len(now) if isinstance(now, list | tuple) else value)
    return out


def _complete(study: Any) -> list[Any]:
    import optuna

    return [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]


def _payloads(data: dict[str, Any], seeds: range, label: str) -> list[dict[str, Any]]:
    return [
        {"run_id": run_id((("tune", label),), s), "cell": [], "seed": s,
         "data": {**data, "seed": s}, "mode": "inmemory"}
        for s in seeds
    ]  # fmt: skip


def tune(
    scenario_path: Path,
    params: list[Param],
    trials: int,
    seeds: range,
    holdout: range,
    out_dir: Path,
    *,
    workers: int = 1,
    overrides: dict[str, Any] | None = None,
    terminal: TextIO = sys.stderr,
) -> dict[str, Any]:
    import optuna

    if set(seeds) & set(holdout):
        raise ConfigError("--holdout: held-out seeds must not be training seeds (--seeds)")
    if trials < 1:
        raise ConfigError(f"--trials {trials}: at least 1")
    base = load_scenario_mapping(scenario_path)
    base.update(overrides or {})
    for p in params:  # both ends must be valid scenarios: a bad key fails here
        for end in (p.low, p.high):
            validate(Scenario, with_gains(base, {p.key: end}), f"{scenario_path} with {p.key}")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{out_dir}: cannot write there: {exc.strerror}") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        study_name="formation-tune",
        storage=f"sqlite:///{(out_dir / STUDY_FILE).resolve()}",
        load_if_exists=True,
        direction="minimize",
    )
    spec = {
        "scenario": str(scenario_path.resolve()),
        "params": [[p.key, p.low, p.high] for p in params],
        "seeds": [seeds.start, seeds.stop],
        "overrides": overrides or {},
    }
    if "spec" in study.user_attrs and study.user_attrs["spec"] != spec:
        raise ConfigError(f"{out_dir}: holds another tuning study ({STUDY_FILE}); use --out")
    study.set_user_attr("spec", spec)
    # Seeded by the trials already there: a resumed study goes on, not over again
    # (a sampler seeded alike would propose its first trials a second time).
    study.sampler = optuna.samplers.TPESampler(seed=len(study.trials))
    finished = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    remaining = max(0, trials - len(finished))
    print(
        f"tune: {len(finished)} trials done in {out_dir / STUDY_FILE}, {remaining} to go, "
        f"{len(seeds)} training seeds, {len(holdout)} held out, {workers} workers",
        file=terminal,
        flush=True,
    )
    with dask_client(workers, None) as client:

        def mean_score(data: dict[str, Any], runs: range, label: str) -> float:
            rows = client.gather(client.map(run_one, _payloads(data, runs, label), pure=False))
            return sum(score(r) for r in rows) / len(rows)

        def objective(trial: optuna.Trial) -> float:
            gains = {p.key: trial.suggest_float(p.key, p.low, p.high) for p in params}
            value = mean_score(with_gains(base, gains), seeds, f"trial-{trial.number}")
            print(f"  trial {trial.number}: {gains} -> {value:.4f}", file=terminal, flush=True)
            return value

        if remaining:
            study.optimize(objective, n_trials=remaining)
        best = dict(study.best_params)
        tuned = with_gains(base, best)
        result = {
            "objective": {
                "saturation_penalty_m_per_pct": SATURATION_PENALTY_M,
                "chatter_penalty_m_per_m_s2": CHATTER_PENALTY_M_PER_M_S2,
                "failed_score_m": FAILED_SCORE_M,
            },
            "trials": len(_complete(study)),
            "best_training_value": study.best_value,
            "best_params": best,
            "scenario_params": {p.key: _current(base, p.key) for p in params},
            "holdout_seeds": [holdout.start, holdout.stop],
            "holdout_value_tuned": mean_score(tuned, holdout, "holdout-tuned"),
            "holdout_value_scenario": mean_score(base, holdout, "holdout-scenario"),
        }
    (out_dir / RESULT_FILE).write_text(json.dumps(result, indent=2) + "\n")
    tuned_file: dict[str, Any] = {
        "base": os.path.relpath(scenario_path.resolve(), out_dir.resolve()),
        "name": f"{base.get('name', 'scenario')}-tuned",
    }
    for key, value in best.items():
        now = _current(base, key)
        many = isinstance(now, list | tuple)
        tuned_file = apply(tuned_file, key, [value] * len(now) if many else value)
    header = f"# formation tune of {scenario_path}: best of {len(_complete(study))} trials\n"
    (out_dir / TUNED_FILE).write_text(header + yaml.safe_dump(tuned_file, sort_keys=False))
    return result
