"""``formation compose``: its command line (the file it writes: ``formation.compose``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

SOURCE_TREE = Path(__file__).resolve().parents[1]
"""The project's source tree, when formation runs from one (``docker/Dockerfile`` in it)."""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    compose: argparse.ArgumentParser = subparsers.add_parser(
        "compose",
        help="a docker compose file for a scenario: one container per process",
        description=(
            "Writes a compose file (and beside it the scenario as the containers fly it): "
            "the plant and one companion per UAV, one network, the run directory on a bind "
            "mount, restart policies from the scenario's supervision. formation/compose.py "
            "says what is written and why; README, 'Docker and multiple hosts'."
        ),
        epilog="exit status: 0 written, 2 bad input",
    )
    compose.add_argument("scenario", metavar="SCENARIO")
    compose.add_argument(
        "--out", metavar="FILE", help="the compose file (default compose-NAME.yaml)"
    )
    compose.add_argument(
        "--image", default="formation-sitl", metavar="NAME", help="the image (formation-sitl)"
    )
    compose.add_argument(
        "--runs",
        default="runs",
        metavar="DIR",
        help="host folder of the run directory, mounted at /runs (runs)",
    )
    compose.add_argument(
        "--gcs-port",
        type=int,
        metavar="PORT",
        help="send the ground-station link to this UDP port of the docker host (e.g. 14550)",
    )
    compose.add_argument(
        "--camera-process",
        action="store_true",
        help="the camera as a container of its own (formation camera on each vehicle's "
        "TCP link), the plant's camera off",
    )
    clock = compose.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="lockstep", action="store_true", default=True)
    clock.add_argument("--realtime", dest="lockstep", action="store_false")
    compose.add_argument("--seed", type=int, help="override the scenario's seed")
    compose.add_argument("--duration", type=float, metavar="S", help="override duration_s")
    compose.set_defaults(func=cmd_compose)
    return compose


def cmd_compose(args: argparse.Namespace) -> int:
    from formation.cli import _overrides
    from formation.compose import ComposeOptions, write_compose
    from formation.config_loading import ConfigError
    from formation.scenario import load_scenario_mapping

    scenario_path = Path(args.scenario)
    if args.gcs_port is not None and not 1 <= args.gcs_port <= 65535:
        raise ConfigError(f"--gcs-port {args.gcs_port}: a UDP port is 1..65535")
    name = str(load_scenario_mapping(scenario_path).get("name", scenario_path.stem))
    out = Path(args.out) if args.out else Path(f"compose-{name}.yaml")
    build = SOURCE_TREE if (SOURCE_TREE / "docker" / "Dockerfile").is_file() else None
    options = ComposeOptions(
        image=args.image,
        runs_dir=Path(args.runs),
        lockstep=args.lockstep,
        gcs_port=args.gcs_port,
        build_context=build,
        camera_process=args.camera_process,
    )
    files = write_compose(scenario_path, out, options, _overrides(args), _flags(args))
    scenario = files.parsed
    count = sum(1 for v in scenario.vehicles if v.companion)
    camera = ", the camera" if args.camera_process else ""
    print(f"{out}: plant{camera} and {count} companions of {scenario.name}; {files.scenario_file}")
    # the commands of the file's header
    for line in files.compose.splitlines()[2:7]:
        print("  " + line.removeprefix("#").strip())
    owner = _runs_owner_problem(Path(args.runs))
    if owner:
        print(f"note: {owner}")
    return 0


def _runs_owner_problem(runs: Path) -> str | None:
    """Why the containers' user may not write the run folder, or None."""
    import os

    uid = int(os.environ.get("FORMATION_UID", "1000"))
    info = runs.stat()
    if uid in (0, info.st_uid) or info.st_mode & 0o002:
        return None
    return (
        f"{runs} belongs to uid {info.st_uid}, the containers run as uid {uid}: set "
        "FORMATION_UID and FORMATION_GID to the folder's owner (e.g. $(id -u), $(id -g))"
    )


def _flags(args: argparse.Namespace) -> str:
    """The flags that change the file, as its header repeats them."""
    words = []
    if args.out:
        words += ["--out", args.out]
    if args.image != "formation-sitl":
        words += ["--image", args.image]
    if args.runs != "runs":
        words += ["--runs", args.runs]
    if args.gcs_port is not None:
        words += ["--gcs-port", str(args.gcs_port)]
    if args.camera_process:
        words.append("--camera-process")
    if not args.lockstep:
        words.append("--realtime")
    if args.seed is not None:
        words += ["--seed", str(args.seed)]
    if args.duration is not None:
        words += ["--duration", f"{args.duration:g}"]
    return "".join(f" {w}" for w in words)
