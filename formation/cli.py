"""The ``formation`` command and its subcommands.

Each subcommand imports only what it needs (a companion beside a real
autopilot never loads the simulator). Configuration problems end the
command with one line on stderr and exit status 2, before anything starts.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, get_args

from pydantic import ValidationError

from formation import camera_cli, compose_cli, sweep_cli
from formation.config_loading import ConfigError
from formation.parent_watch import ParentWatch
from formation.workers import AUTO_WORKERS_ABOVE_UAVS, PerProcess, parse_per_process
from mavlink_dialect.config_base import Address, AutopilotKind

EXIT_CONFIG = 2
EXIT_INTERRUPTED = 130


def parse_udpout(text: str) -> Address:
    """``udpout:HOST:PORT`` as an address."""
    scheme, _, rest = text.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme != "udpout" or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--gcs: expected udpout:HOST:PORT, got {text!r}")
    return Address(host=host, port=int(port))


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if getattr(args, "seed", None) is not None:
        out["seed"] = args.seed
    if getattr(args, "duration", None) is not None:
        out["duration_s"] = args.duration
    return out


def _add_clock(parser: argparse.ArgumentParser) -> None:
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument(
        "--lockstep",
        dest="lockstep",
        action="store_true",
        default=True,
        help="step when every companion has answered (default; runs repeat exactly)",
    )
    clock.add_argument(
        "--realtime", dest="lockstep", action="store_false", help="step on the wall clock"
    )


def _add_overrides(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument("--duration", type=float, metavar="S", help="override duration_s")


def _add_parent_pid(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--parent-pid", type=int, metavar="PID", help="stop when this parent process is gone"
    )


def cmd_plant(args: argparse.Namespace) -> int:
    from formation.run import prepare
    from formation.scenario import plant_config
    from sitl_plant.runner import PlantRunner, PlantStartError

    out_arg = Path(args.out) if args.out else None
    gcs = parse_udpout(args.gcs) if args.gcs else None
    # The run directory gets the scenario as flown (overrides applied): `report` reads it.
    scenario, out, _ = prepare(
        Path(args.scenario), _overrides(args), out_arg, "plant", gcs, starts_companions=False
    )
    config = plant_config(scenario, gcs)
    try:
        runner = PlantRunner(
            config,
            out,
            lockstep=args.lockstep,
            progress=sys.stdout if args.progress or args.supervised else None,
            stop_check=ParentWatch(args.parent_pid).orphaned,
            control_fd=sys.stdin.fileno() if args.supervised else None,
        )
        return runner.run()
    except PlantStartError as exc:
        print(f"formation plant: {exc}", file=sys.stderr)
        return EXIT_CONFIG


def cmd_companion(args: argparse.Namespace) -> int:
    from companion.config import CompanionConfig
    from companion.runner import CompanionRunner, CompanionStartError, run_companions
    from formation.config_loading import load_mapping, validate

    if args.uavs is not None:
        return _companion_worker(args)
    if args.control:
        raise ConfigError("--control goes with --uavs (a worker's kill lines)")
    if (args.scenario is None) == (args.config is None):
        raise ConfigError("give either --scenario FILE --uav SYSID or --config FILE")
    if args.config is not None:
        config = validate(CompanionConfig, load_mapping(Path(args.config)), args.config)
    else:
        from formation.scenario import companion_config, load_scenario

        if args.uav is None:
            raise ConfigError("--scenario needs --uav SYSID")
        scenario = load_scenario(Path(args.scenario))
        lockstep = True if args.lockstep_flag is None else args.lockstep_flag
        config = companion_config(scenario, args.uav, lockstep=lockstep)
    config = _network_overrides(config, args)
    stats = Path(args.stats) if args.stats else None
    try:
        runner = CompanionRunner(config, stats)
        return run_companions([runner], ParentWatch(args.parent_pid).orphaned)
    except CompanionStartError as exc:
        print(f"formation companion: {exc}", file=sys.stderr)
        return EXIT_CONFIG


WORKER_EXCLUDES = (
    "config",
    "uav",
    "link",
    "plant_host",
    "plant_port",
    "camera_host",
    "camera_port",
)
"""Flags that name one UAV's settings: not with ``--uavs``."""


def _companion_worker(args: argparse.Namespace) -> int:
    """``--uavs``: several companions of a scenario in this one process."""
    from companion.runner import CompanionRunner, CompanionStartError, run_companions
    from formation.scenario import companion_config, load_scenario

    given = [
        f"--{name.replace('_', '-')}" for name in WORKER_EXCLUDES if getattr(args, name) is not None
    ]
    if given:
        raise ConfigError(f"--uavs takes its UAVs' settings from --scenario, not {given[0]}")
    if args.scenario is None:
        raise ConfigError("--uavs needs --scenario FILE")
    if args.stats and "{sysid}" not in args.stats:
        raise ConfigError("--stats with --uavs needs {sysid} in its path (one file each)")
    if len(set(args.uavs)) != len(args.uavs):
        raise ConfigError("--uavs: a UAV is named twice")
    scenario = load_scenario(Path(args.scenario))
    lockstep = True if args.lockstep_flag is None else args.lockstep_flag
    runners = []
    for sysid in args.uavs:
        config = companion_config(scenario, sysid, lockstep=lockstep)
        if args.autopilot is not None:
            config = config.model_copy(update={"autopilot": args.autopilot})
        stats = Path(args.stats.replace("{sysid}", str(sysid))) if args.stats else None
        runners.append(CompanionRunner(config, stats))
    # A log line the supervisor never takes for a companion's last words ("---").
    print(f"--- companion worker: UAVs {' '.join(map(str, args.uavs))}", file=sys.stderr)
    control = sys.stdin.fileno() if args.control else None
    try:
        return run_companions(runners, ParentWatch(args.parent_pid).orphaned, control)
    except CompanionStartError as exc:
        print(f"formation companion: {exc}", file=sys.stderr)
        return EXIT_CONFIG


def _network_overrides(config: Any, args: argparse.Namespace) -> Any:
    from companion.link_transport import LinkUrlError, parse_link_url

    network = config.network
    autopilot, camera = network.autopilot, network.camera_listen
    udpout = args.plant_host is not None or args.plant_port is not None
    if args.link is not None and udpout:
        raise ConfigError("--link and --plant-host/--plant-port exclude each other")
    link = network.link if args.link is None and not udpout else args.link
    try:
        if link is not None:
            parse_link_url(link)
    except LinkUrlError as exc:
        where = "--link" if args.link is not None else f"{args.config}: network.link"
        raise ConfigError(f"{where}: {exc}") from None
    try:  # built anew, not copied: the flags' values are validated like the file's
        autopilot = Address(
            host=args.plant_host if args.plant_host is not None else autopilot.host,
            port=args.plant_port if args.plant_port is not None else autopilot.port,
        )
        camera = Address(
            host=args.camera_host if args.camera_host is not None else camera.host,
            port=args.camera_port if args.camera_port is not None else camera.port,
        )
    except ValidationError as exc:
        problem = exc.errors()[0]["msg"]
        raise ConfigError(
            f"--plant-host/--plant-port/--camera-host/--camera-port: {problem}"
        ) from None
    updates: dict[str, Any] = {
        "network": network.model_copy(
            update={"autopilot": autopilot, "camera_listen": camera, "link": link}
        )
    }
    if args.config is not None and args.lockstep_flag is not None:
        updates["lockstep"] = args.lockstep_flag
    if args.autopilot is not None:
        updates["autopilot"] = args.autopilot
    return config.model_copy(update=updates)


def cmd_run(args: argparse.Namespace) -> int:
    from formation.run import run_formation

    outcome = run_formation(
        Path(args.scenario),
        lockstep=args.lockstep,
        out=Path(args.out) if args.out else None,
        overrides=_overrides(args),
        gcs=parse_udpout(args.gcs) if args.gcs else None,
        plots=not args.no_plots,
        companions_per_process=args.companions_per_process,
    )
    print(outcome.message, file=sys.stderr if not outcome.completed else sys.stdout)
    if outcome.completed:
        return 0
    return EXIT_INTERRUPTED if outcome.message.startswith("interrupted") else 1


def cmd_keygen(args: argparse.Namespace) -> int:
    from mavlink_dialect.signing_keys import write_new_key

    path = Path(args.path)
    try:
        write_new_key(path, hex_key=args.hex)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    form = "64 hex digits" if args.hex else "a passphrase line (MAVProxy: signing key TEXT)"
    print(f"{path}: a fresh MAVLink 2 signing key, mode 0600, as {form}")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from companion.core import desired_path
    from formation.scenario import companion_config, load_scenario
    from formation.trajectory_bounds import check_trajectory_bounds

    scenario = load_scenario(Path(args.scenario))
    print(f"{args.scenario}: valid ({len(scenario.vehicles)} UAVs, {scenario.duration_s:g} s)")
    leaders = [v for v in scenario.vehicles if v.role == "leader"]
    if not leaders:
        print("no leader: no desired path to check")
        return 0
    leader = leaders[0]
    path = desired_path(companion_config(scenario, leader.sysid, lockstep=True))
    assert path is not None
    a_max = scenario.limits(scenario.index_of(leader.sysid)).a_max_m_s2
    bounds = check_trajectory_bounds(path, scenario.duration_s, a_max)
    print(format_bounds(bounds))
    return 0 if bounds.flyable else 1


def cmd_sitl_homes(args: argparse.Namespace) -> int:
    from formation.scenario import load_scenario
    from formation.sitl_homes import sitl_homes

    for sysid, location in sitl_homes(load_scenario(Path(args.scenario))):
        print(f"{sysid} {location}")
    return 0


def format_bounds(b: Any) -> str:
    axes = ("a_x", "a_y", "a_z")
    lines = [
        f"trajectory bounds over {b.duration_s:g} s (Eqs. 19-31, derived from Eqs. 21-23):",
        f"  lambda1 = sup|g'| = {b.lambda1:.4g}   lambda2 = sup|g''| = {b.lambda2:.4g}",
        f"  mu1     = sup|h'| = {b.mu1:.4g}   mu2     = sup|h''| = {b.mu2:.4g}",
        f"  sup|f'| = {b.sup_f_dot_m_s:.4g} m/s   sup|f''| = {b.sup_f_ddot_m_s2:.4g} m/s^2",
        "  axis   limit   sufficient bound   exact max along the path",
    ]
    for i, name in enumerate(axes):
        lines.append(
            f"  {name}   {b.a_max_m_s2[i]:6.3g}   {b.sufficient_bound_m_s2[i]:16.4g}"
            f"   {b.max_required_m_s2[i]:10.4g} (t = {b.time_of_max_required_s[i]:.2f} s)"
        )
    verdict = "can" if b.flyable else "CANNOT"
    sufficient = "holds" if b.sufficient_condition_holds else "does not hold"
    lines.append(
        f"the path {verdict} be flown within the input limits "
        f"(the sufficient condition {sufficient})"
    )
    return "\n".join(lines)


def cmd_report(args: argparse.Namespace) -> int:
    from formation.run import report

    report(Path(args.run_dir), plots=not args.no_plots)
    return 0


def cmd_tlog(args: argparse.Namespace) -> int:
    from formation.tlog_dump import dump_lines

    path = Path(args.path)
    types = [t.strip() for t in args.types.split(",")] if args.types else None
    try:
        for line in dump_lines(path / "telemetry.tlog" if path.is_dir() else path, types):
            print(line)
    except BrokenPipeError:  # `| head` closed the pipe: stop quietly (Python's own advice)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from formation.bench import run_bench

    if args.sweep is not None:
        from formation.bench_sweep import bench_sweep
        from formation.extras import require

        require("formation bench --sweep", "distributed", "pyarrow", "tqdm")
        if args.sweep < 1 or min(args.sweep_workers) < 1:
            raise ConfigError("--sweep N and --sweep-workers: at least 1")
        name = args.scenarios[0] if args.scenarios else "case1"
        from formation.bench import CONFIGS

        path = Path(name) if name.endswith(".yaml") else CONFIGS / f"{name}.yaml"
        print(bench_sweep(path, args.sweep, args.sweep_workers, Path(args.out), args.duration))
        return 0

    print(
        run_bench(
            scenarios=args.scenarios,
            uavs=args.uavs,
            duration_s=args.duration,
            realtime=args.realtime,
            out=Path(args.out),
            loopback=args.loopback,
            as_json=args.json,
            companions_per_process=args.companions_per_process,
        )
    )
    return 0


BUDGET_FLAGS = ("--seeds", "--duration", "--bisection-steps", "--max-delay")


def cmd_latency_budget(args: argparse.Namespace) -> int:
    from formation.extras import require

    require("formation latency-budget", "matplotlib", "cvxpy")  # Clarabel, else SCS
    from formation.latency_budget import SimulationSettings
    from formation.latency_budget_report import run_latency_budget

    given = {
        "seeds": args.seeds,
        "duration_s": args.duration,
        "bisection_steps": args.bisection_steps,
        "max_added_s": args.max_delay,
    }
    for flag, value in zip(BUDGET_FLAGS, given.values(), strict=True):
        if value is not None and not value > 0:
            raise ConfigError(f"{flag}: must be positive, got {value}")
    simulation = None
    if not args.no_simulation:
        simulation = SimulationSettings(**{k: v for k, v in given.items() if v is not None})
    out = Path(args.out) if args.out else None
    return run_latency_budget(Path(args.scenario), out, args.json, simulation)


def _per_process(text: str) -> PerProcess:
    try:
        return parse_per_process(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation",
        description="MAVLink SITL of vision-based fixed-wing UAV formations.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    plant = sub.add_parser("plant", help="run the simulated world and its autopilots")
    plant.add_argument("--scenario", required=True, metavar="FILE")
    _add_clock(plant)
    plant.add_argument("--out", metavar="DIR", help="run directory (default runs/NAME-plant)")
    plant.add_argument("--gcs", metavar="udpout:HOST:PORT", help="ground-station link")
    plant.add_argument("--progress", action="store_true", help="print progress lines")
    plant.add_argument(
        "--supervised",
        action="store_true",
        help="print 'event KIND uav=SYSID t=S' lines on stdout and read 'died SYSID "
        "[RESTART_AFTER_S]' lines on stdin (formation run's supervision)",
    )
    _add_overrides(plant)
    _add_parent_pid(plant)
    plant.set_defaults(func=cmd_plant)

    companion = sub.add_parser("companion", help="run the flight code of one UAV")
    companion.add_argument(
        "--scenario", metavar="FILE", help="take this UAV's settings from a scenario"
    )
    companion.add_argument(
        "--uav", type=int, metavar="SYSID", help="the UAV's system id (with --scenario)"
    )
    companion.add_argument(
        "--uavs",
        type=int,
        nargs="+",
        metavar="SYSID",
        help="several UAVs' companions in this one process (with --scenario; each keeps its "
        "own sockets, ports and system id): formation run --companions-per-process",
    )
    companion.add_argument(
        "--control",
        action="store_true",
        help="with --uavs: read 'kill SYSID' lines on stdin (formation run's scripted kills)",
    )
    companion.add_argument("--config", metavar="FILE", help="a companion-only settings file")
    clock = companion.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="lockstep_flag", action="store_const", const=True)
    clock.add_argument("--realtime", dest="lockstep_flag", action="store_const", const=False)
    companion.add_argument(
        "--link",
        metavar="URL",
        help="the autopilot's MAVLink link: udpout:HOST:PORT (send there, take the replies; "
        "the default, to the settings' autopilot address), udp:HOST:PORT (listen there, "
        "answer the last sender, e.g. PX4 SITL's 14540 + instance) or tcp:HOST:PORT "
        "(connect, reconnect when it drops, e.g. ArduPilot SITL's 5760 + 10 * instance)",
    )
    companion.add_argument(
        "--plant-host", help="override the autopilot's host (its udpout link; not with --link)"
    )
    companion.add_argument(
        "--plant-port",
        type=int,
        help="override the autopilot's link port (its udpout link; not with --link)",
    )
    companion.add_argument(
        "--autopilot",
        choices=get_args(AutopilotKind),
        help="the autopilot flown, overriding the settings': what the companion sends and "
        "how it engages",
    )
    companion.add_argument(
        "--camera-host",
        help="override the camera listen address (e.g. 0.0.0.0 in a container, whose own "
        "address may change when it restarts or reconnects)",
    )
    companion.add_argument("--camera-port", type=int, help="override the camera listen port")
    companion.add_argument(
        "--stats",
        metavar="FILE",
        help="write counters and latencies here at exit (with --uavs: a path with {sysid})",
    )
    _add_parent_pid(companion)
    companion.set_defaults(func=cmd_companion, lockstep_flag=None)

    run = sub.add_parser(
        "run",
        help="fly a scenario: the plant and one companion per UAV",
        epilog="exit status: 0 completed, 1 failed (the plant failed, or a companion died "
        "and no restart made good), 2 bad input, 130 interrupted",
    )
    run.add_argument("scenario", metavar="SCENARIO")
    _add_clock(run)
    run.add_argument("--out", metavar="DIR", help="run directory (default runs/NAME-UTCTIME)")
    run.add_argument(
        "--no-plots",
        action="store_true",
        help="metrics.json and the summary only (formation report DIR draws them later)",
    )
    run.add_argument(
        "--gcs",
        metavar="udpout:HOST:PORT",
        help="ground-station link (real time: udpout:127.0.0.1:14550 by default)",
    )
    run.add_argument(
        "--companions-per-process",
        type=_per_process,
        default="auto",
        metavar="K|auto",
        help="host K UAVs' companions in each process (each keeps its own sockets, ports "
        "and system id); auto (default): one process per UAV up to "
        f"{AUTO_WORKERS_ABOVE_UAVS} UAVs, above that about one process per core",
    )
    _add_overrides(run)
    run.set_defaults(func=cmd_run)

    keygen = sub.add_parser(
        "keygen",
        help="write a fresh MAVLink 2 signing key file (mode 0600)",
        epilog="exit status: 0 written, 2 not written (the file exists, or cannot be made)",
    )
    keygen.add_argument("path", metavar="PATH")
    keygen.add_argument(
        "--hex",
        action="store_true",
        help="64 hex digits instead of a passphrase line ('passphrase: TEXT', the key "
        "being SHA-256 of TEXT, as MAVProxy's signing key TEXT derives it)",
    )
    keygen.set_defaults(func=cmd_keygen)

    check = sub.add_parser("check", help="validate a scenario and check its path's input bounds")
    check.add_argument("scenario", metavar="SCENARIO")
    check.set_defaults(func=cmd_check)

    homes = sub.add_parser(
        "sitl-homes",
        help="where each real SITL instance starts for a scenario (LAT,LON,ALT,HEADING)",
    )
    homes.add_argument("scenario", metavar="SCENARIO")
    homes.set_defaults(func=cmd_sitl_homes)

    rep = sub.add_parser("report", help="metrics.json and plots of a run directory")
    rep.add_argument("run_dir", metavar="DIR")
    rep.add_argument("--no-plots", action="store_true", help="metrics.json and the summary only")
    rep.set_defaults(func=cmd_report)

    tlog = sub.add_parser("tlog", help="a run's MAVLink log as text, formation dialect included")
    tlog.add_argument("path", metavar="DIR|FILE", help="a run directory or a .tlog")
    tlog.add_argument("--types", metavar="A,B", help="only these message types")
    tlog.set_defaults(func=cmd_tlog)

    bench = sub.add_parser("bench", help="measure speed and latency (figures, not a test)")
    bench.add_argument(
        "--scenarios",
        nargs="*",
        default=["case1", "case3"],
        metavar="NAME",
        help="configs/NAME.yaml or a path (default: case1 case3)",
    )
    bench.add_argument(
        "--uavs",
        nargs="*",
        type=int,
        default=[],
        metavar="N",
        help="also generated scenarios of N UAVs each (e.g. 8 64 128)",
    )
    bench.add_argument("--duration", type=float, metavar="S", help="override every duration_s")
    bench.add_argument("--realtime", action="store_true", help="also fly each in real time")
    bench.add_argument(
        "--loopback",
        action="store_true",
        help="also what a loopback datagram between two processes costs",
    )
    bench.add_argument(
        "--companions-per-process",
        nargs="+",
        type=_per_process,
        default=["auto"],
        metavar="K|auto",
        help="fly the processes' runs with K companions per process, once for each value "
        "given (default: auto, as formation run)",
    )
    bench.add_argument(
        "--sweep",
        type=int,
        metavar="N",
        help="instead: the wall time of an N-run sweep of the first scenario on each "
        "--sweep-workers count",
    )
    bench.add_argument(
        "--sweep-workers", nargs="+", type=int, default=[1, 2], metavar="N", help="(1 2)"
    )
    bench.add_argument("--out", default="runs/bench", metavar="DIR")
    bench.add_argument(
        "--json", action="store_true", help="the results as JSON (one object per run)"
    )
    bench.set_defaults(func=cmd_bench)
    camera_cli.add_parser(sub)
    compose_cli.add_parser(sub)
    sweep_cli.add_parsers(sub)
    _add_latency_budget(sub)
    return parser


def _add_latency_budget(sub: Any) -> None:
    budget = sub.add_parser(
        "latency-budget",
        help="extra delay each follower loop tolerates: exact linear margin, LMI bound, "
        "simulated (docs/latency-budget.md)",
        epilog="exit status: 0 done, 2 bad input (no such scenario, no followers)",
    )
    budget.add_argument("scenario", metavar="SCENARIO")
    budget.add_argument("--json", action="store_true", help="print the result as JSON")
    budget.add_argument(
        "--out",
        metavar="DIR",
        help="where the JSON and plot go (default runs/latency-budget-NAME-UTCTIME)",
    )
    budget.add_argument("--seeds", type=int, metavar="N", help="simulate N seeds (default 3)")
    budget.add_argument(
        "--duration", type=float, metavar="S", help="simulated duration (default the scenario's)"
    )
    budget.add_argument(
        "--bisection-steps", type=int, metavar="N", help="at most N bisection steps (default 6)"
    )
    budget.add_argument(
        "--max-delay",
        type=float,
        metavar="S",
        help="largest added delay simulated (default twice the exact margin)",
    )
    budget.add_argument("--no-simulation", action="store_true", help="the linear figures only")
    budget.set_defaults(func=cmd_latency_budget)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except ConfigError as exc:
        print(f"formation {args.command}: {exc}", file=sys.stderr)
        return EXIT_CONFIG


if __name__ == "__main__":
    sys.exit(main())
