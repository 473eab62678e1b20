"""The search that chose ``configs/case3-ca.yaml``'s gains (README, "Beyond the paper").

An Optuna TPE search over the command filter (lead, rate limit), the differentiators'
R, the boundary layer, the jerk sigma, the NIS gate, the rejections before a restart
and the per-axis outer and inner gains, each trial flying case 3 in memory on several
seeds. The objective is the worst follower's saturated share (%) over the seeds, plus
penalties once the worst RMS error (last 10 s) passes 0.125 m, the slowest settling
5 s or the worst chatter 0.22 m/s^2 -- issue 12's bounds (0.15 m, 6 s, 0.25 m/s^2,
2 %) with a margin. Trials go to an SQLite study, so several processes can share one
and a stopped search resumes::

    .venv/bin/python docs/scripts/tune_case3_ca.py STUDY.db --seeds 0,1,2 --from-scenario
    .venv/bin/python docs/scripts/tune_case3_ca.py STUDY.db --best   # its best, as YAML

It needs the ``sweep`` extra (optuna). ``formation tune`` is the general tool; its
objective (RMS + 0.01 saturation % + 0.05 chatter) does not bound the saturation.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import yaml

from formation.scenario import _merged as merged  # a scenario's base: merging
from formation.scenario import load_scenario_mapping
from formation.sweep_worker import fly_in_memory, summarise

SCENARIO = Path(__file__).resolve().parents[2] / "configs" / "case3-ca.yaml"
RANGES: dict[str, tuple[float, float]] = {
    "lead": (0.6, 1.1),
    "eta": (0.5, 0.85),
    "R": (12.0, 30.0),
    "phi": (0.2, 0.5),
    "jerk": (3.0, 7.0),
    "gate": (16.27, 80.0),
    "a0": (0.9, 1.5),
    "a1": (0.6, 1.4),
    "a2": (1.2, 1.7),
    "rho0": (0.8, 1.5),
    "rho1": (1.3, 2.5),
    "rho2": (0.7, 1.6),
    "k0": (0.5, 1.2),
    "k1": (2.2, 3.0),
    "k2": (0.9, 2.0),
    "b0": (0.1, 0.4),
    "b1": (0.35, 0.75),
    "b2": (0.25, 0.7),
    "ri0": (4.0, 6.5),
    "ri1": (5.5, 8.0),
    "ri2": (2.0, 6.0),
}
"""Around what a first, wider search (tau fixed at the paper's 0.05) found."""


def changes(p: dict[str, Any]) -> dict[str, Any]:
    """The scenario keys of a trial's parameters."""

    def triple(name: str) -> list[float]:
        return [round(p[f"{name}{i}"], 3) for i in range(3)]

    return {
        "controller": {
            "outer": {"a": triple("a"), "rho": triple("rho")},
            "inner": {
                "k": triple("k"),
                "tau": [0.05, 0.05, 0.05],
                "b": triple("b"),
                "rho": triple("ri"),
                "boundary_layer": round(p["phi"], 3),
            },
            "differentiator": {"form": "critical", "R": round(p["R"], 3), "initial": "first_input"},
            "command_filter": {"lead": round(p["lead"], 3), "rate_limit": round(p["eta"], 3)},
        },
        "estimator": {
            "jerk_sigma_m_s3": round(p["jerk"], 3),
            "gate_nis": round(p["gate"], 3),
            "reinit_after_rejections": int(p["reinit"]),
        },
    }


def current(data: dict[str, Any]) -> dict[str, Any]:
    """The trial parameters of a scenario mapping (what :func:`changes` writes)."""
    c, e = data["controller"], data["estimator"]
    p: dict[str, Any] = {
        "lead": c["command_filter"]["lead"],
        "eta": c["command_filter"]["rate_limit"],
        "R": c["differentiator"]["R"],
        "phi": c["inner"]["boundary_layer"],
        "jerk": e["jerk_sigma_m_s3"],
        "gate": e["gate_nis"],
        "reinit": e["reinit_after_rejections"],
    }
    for name, values in (
        ("a", c["outer"]["a"]),
        ("rho", c["outer"]["rho"]),
        ("k", c["inner"]["k"]),
        ("b", c["inner"]["b"]),
        ("ri", c["inner"]["rho"]),
    ):
        p.update({f"{name}{i}": v for i, v in enumerate(values)})
    return p


def worst(p: dict[str, Any], seeds: list[int]) -> dict[str, float]:
    """The worst follower's figures over the seeds."""
    base = merged(load_scenario_mapping(SCENARIO), changes(p))
    rows = []
    for seed in seeds:
        metrics = fly_in_memory({**base, "seed": seed})
        followers = [v for v in metrics["vehicles"] if v["role"] == "follower"]
        settle = summarise(metrics)["max_settle_s"]  # None: some UAV never settles
        rows.append(
            {
                "rms": max(v["rms_error_last_10s_m"] for v in followers),
                "sat": 100.0 * max(v["saturated_fraction"] for v in followers),
                "chat": max(v["input_chatter_m_s2"] for v in followers),
                "settle": 60.0 if settle is None else settle,
            }
        )
    return {key: max(row[key] for row in rows) for key in rows[0]}


def score(w: dict[str, float]) -> float:
    return (
        w["sat"]
        + 200.0 * max(0.0, w["rms"] - 0.125)
        + 5.0 * max(0.0, w["settle"] - 5.0)
        + 50.0 * max(0.0, w["chat"] - 0.22)
    )


def main() -> None:
    import optuna

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("study", type=Path)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--sampler-seed", type=int, default=0)
    parser.add_argument("--best", action="store_true", help="print the best trial's keys")
    parser.add_argument(
        "--from-scenario", action="store_true", help="try the scenario's own values first"
    )
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    study = optuna.create_study(
        storage=f"sqlite:///{args.study}",
        study_name="case3-ca",
        load_if_exists=True,
        sampler=optuna.samplers.TPESampler(seed=args.sampler_seed + len(seeds) * 1000),
    )
    if args.best:
        print(yaml.safe_dump(changes(study.best_trial.params), sort_keys=False))
        print(f"# worst over seeds {args.seeds}: {study.best_trial.user_attrs}")
        return

    if args.from_scenario:
        study.enqueue_trial(current(load_scenario_mapping(SCENARIO)))

    def objective(trial: optuna.Trial) -> float:
        p: dict[str, Any] = {k: trial.suggest_float(k, lo, hi) for k, (lo, hi) in RANGES.items()}
        p["reinit"] = trial.suggest_int("reinit", 10, 40)
        w = worst(p, seeds)
        for key, value in w.items():
            trial.set_user_attr(key, value)
        return score(w)

    study.optimize(objective, n_trials=args.trials)


if __name__ == "__main__":
    main()
