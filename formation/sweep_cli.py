"""``formation sweep`` and ``formation sweep-report``: their command lines."""

from __future__ import annotations

import argparse
import datetime as dt
from pathlib import Path
from typing import Any


def add_parsers(subparsers: Any) -> None:
    sweep: argparse.ArgumentParser = subparsers.add_parser(
        "sweep",
        help="many runs of a scenario (settings x seeds) on Dask, one row each in a "
        "results table; resumes",
        epilog="exit status: 0 every run ok, 1 some runs failed (rows with their errors), "
        "2 bad input",
    )
    sweep.add_argument(
        "scenario", metavar="SCENARIO", help="a scenario, or a sweep file (configs/sweeps/)"
    )
    sweep.add_argument(
        "--seeds", metavar="A:B", help="seeds A..B-1, or N (a sweep file gives its own)"
    )
    sweep.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a scenario key path and its values (repeat: the cartesian product)",
    )
    sweep.add_argument("--mode", choices=("inmemory", "processes"), default="inmemory")
    where = sweep.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N", help="local workers (default: cores)")
    where.add_argument("--scheduler", metavar="tcp://HOST:8786", help="a Dask scheduler")
    sweep.add_argument("--out", metavar="DIR", help="default runs/sweep-NAME-UTCTIME")
    sweep.add_argument("--duration", type=float, metavar="S", help="override duration_s")
    sweep.add_argument("--no-report", action="store_true", help="leave the report to sweep-report")
    sweep.set_defaults(func=cmd_sweep)

    tune = subparsers.add_parser(
        "tune",
        help="tune gains with Optuna (TPE) over training seeds, check them on held-out seeds",
        epilog="formation/tune.py gives the objective; exit status: 0 done, 2 bad input",
    )
    tune.add_argument("scenario", metavar="SCENARIO")
    tune.add_argument(
        "--param",
        dest="params",
        action="append",
        required=True,
        metavar="KEY=LOW:HIGH",
        help="a scenario key path and its range (repeat)",
    )
    tune.add_argument("--trials", type=int, required=True, metavar="N", help="trials in all")
    tune.add_argument("--seeds", required=True, metavar="A:B", help="training seeds A..B-1")
    tune.add_argument("--holdout", required=True, metavar="C:D", help="held-out seeds C..D-1")
    tune.add_argument("--workers", type=int, metavar="N", help="local workers (default: cores)")
    tune.add_argument("--out", metavar="DIR", help="default runs/tune-NAME-UTCTIME")
    tune.add_argument("--duration", type=float, metavar="S", help="override duration_s")
    tune.set_defaults(func=cmd_tune)

    report = subparsers.add_parser(
        "sweep-report", help="success rates, percentiles and plots of a sweep's results table"
    )
    report.add_argument("out_dir", metavar="DIR")
    report.set_defaults(func=cmd_sweep_report)


def cmd_sweep(args: argparse.Namespace) -> int:
    import os

    from formation.config_loading import ConfigError
    from formation.extras import require
    from formation.scenario import load_scenario_mapping

    require("formation sweep", "distributed", "pyarrow", "tqdm")
    from formation.config_loading import load_mapping
    from formation.sweep import run_sweep
    from formation.sweep_file import is_sweep_file, load_sweep_file
    from formation.sweep_grid import Setting, parse_seeds, parse_setting

    scenario_path = Path(args.scenario)
    settings: list[Setting] = []
    fixed: tuple[tuple[str, object], ...] = ()
    file_seeds = None
    if is_sweep_file(load_mapping(scenario_path)):
        spec = load_sweep_file(scenario_path)
        scenario_path, file_seeds, fixed = spec.scenario_path, spec.seeds, spec.fixed
        settings = list(spec.settings)
    if args.seeds is None and file_seeds is None:
        raise ConfigError("formation sweep: --seeds A:B is needed (a scenario has no seeds)")
    seeds = parse_seeds(args.seeds) if args.seeds is not None else file_seeds
    assert seeds is not None
    settings += [parse_setting(text) for text in args.settings]
    workers = args.workers if args.workers is not None else max(1, os.cpu_count() or 1)
    if workers < 1:
        raise ConfigError(f"--workers {workers}: at least 1")
    name = load_scenario_mapping(scenario_path).get("name", scenario_path.stem)
    if fixed or file_seeds is not None:
        name = Path(args.scenario).stem
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{name}-{stamp}"
    overrides = {"duration_s": args.duration} if args.duration is not None else {}
    outcome = run_sweep(
        scenario_path,
        settings,
        seeds,
        out,
        mode=args.mode,
        workers=workers,
        scheduler=args.scheduler,
        overrides=overrides,
        fixed=fixed,
    )
    lost = f", {outcome.lost} lost (run it again)" if outcome.lost else ""
    print(
        f"{out}: {outcome.runs} runs, {outcome.skipped} were done already, "
        f"{outcome.ran} ran, {outcome.failed} failed{lost}"
    )
    if not args.no_report:
        _report(out)
    return 1 if outcome.failed or outcome.failed_before or outcome.lost else 0


def cmd_tune(args: argparse.Namespace) -> int:
    import os

    from formation.extras import require
    from formation.scenario import load_scenario_mapping
    from formation.sweep_grid import parse_seeds

    require("formation tune", "distributed", "optuna")
    from formation.config_loading import ConfigError
    from formation.tune import parse_param, tune

    params = [parse_param(text) for text in args.params]
    seeds, holdout = parse_seeds(args.seeds), parse_seeds(args.holdout, "--holdout")
    scenario_path = Path(args.scenario)
    name = load_scenario_mapping(scenario_path).get("name", scenario_path.stem)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    out = Path(args.out) if args.out else Path("runs") / f"tune-{name}-{stamp}"
    workers = args.workers if args.workers is not None else max(1, os.cpu_count() or 1)
    if workers < 1:
        raise ConfigError(f"--workers {workers}: at least 1")
    overrides = {"duration_s": args.duration} if args.duration is not None else {}
    result = tune(
        scenario_path, params, args.trials, seeds, holdout, out,
        workers=workers, overrides=overrides,
    )  # fmt: skip
    print(f"{out}: {result['trials']} trials; best on the training seeds "
          f"{result['best_training_value']:.4f} with {result['best_params']}")  # fmt: skip
    print(f"  held-out seeds {args.holdout}: tuned {result['holdout_value_tuned']:.4f}, "
          f"the scenario's own {result['scenario_params']} "
          f"{result['holdout_value_scenario']:.4f}")  # fmt: skip
    print(f"  {out / 'tuned.yaml'}")
    return 0


def _report(out: Path) -> None:
    from formation.sweep_report import sweep_report

    text, made = sweep_report(out)
    print(text, end="")
    if made:
        print("plots: " + ", ".join(p.name for p in made))


def cmd_sweep_report(args: argparse.Namespace) -> int:
    from formation.config_loading import ConfigError
    from formation.extras import require
    from formation.sweep_table import RESULTS_PARQUET

    require("formation sweep-report", "pyarrow")
    out = Path(args.out_dir)
    if not (out / RESULTS_PARQUET).exists():
        raise ConfigError(f"{out}: no {RESULTS_PARQUET}: not a sweep folder")
    _report(out)
    return 0
