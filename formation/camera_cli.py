"""``formation camera``: its command line, checked before anything opens.

``--vehicle SYSID=URL`` (repeated) names each vehicle the camera observes
and the link its telemetry comes on; vehicles may share a URL. Every one
must be a UAV of the scenario, none may be given twice.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from formation.config_loading import ConfigError

EXIT_CONFIG = 2


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    camera: argparse.ArgumentParser = subparsers.add_parser(
        "camera",
        help="the scenario's camera for any MAVLink fleet (CAMERA_RELATIVE_BEARING to companions)",
        description=(
            "Takes each vehicle's GLOBAL_POSITION_INT and ATTITUDE, sends the companions the "
            "camera packets the plant would (its camera model and the scenario's camera "
            "section). Beside this project's plant, give the plant a scenario with "
            "camera: {enabled: false}. Runs until SIGINT or SIGTERM; "
            "formation/camera_bridge.py says how states and time bases are taken."
        ),
    )
    camera.add_argument("--scenario", required=True, metavar="FILE")
    camera.add_argument(
        "--vehicle",
        action="append",
        required=True,
        metavar="SYSID=URL",
        help="a vehicle and its link: udp:HOST:PORT (listen), udpout:HOST:PORT or tcp:HOST:PORT",
    )
    camera.add_argument(
        "--time-base",
        choices=("shared", "wall"),
        default="shared",
        help="shared: one time_boot_ms clock for all (this plant, lockstep); "
        "wall: separate real-time vehicles, each clock's offset estimated",
    )
    camera.add_argument(
        "--position",
        choices=("global", "local"),
        default="global",
        help="global: GLOBAL_POSITION_INT around the scenario's home (any fleet); local: "
        "LOCAL_POSITION_NED, where every vehicle's origin is home (this project's plant)",
    )
    camera.add_argument("--stats", metavar="FILE", help="counters as JSON (each second, at exit)")
    camera.add_argument("--seed", type=int, help="override the scenario's seed")
    camera.set_defaults(func=run)
    return camera


def parse_vehicles(texts: list[str]) -> dict[int, str]:
    """``SYSID=URL`` pairs as system id -> normalised URL."""
    from formation.camera_runner import LinkUrlError, parse_link_url

    out: dict[int, str] = {}
    for text in texts:
        sysid, sep, url = text.partition("=")
        if not sep or not sysid.isdigit() or not 1 <= int(sysid) <= 255:
            raise ConfigError(f"--vehicle: expected SYSID=URL with SYSID in 1..255, got {text!r}")
        try:
            link = parse_link_url(url)
        except LinkUrlError as exc:
            raise ConfigError(f"--vehicle {sysid}: {exc}") from None
        if int(sysid) in out:
            raise ConfigError(f"--vehicle: {sysid} is given twice")
        out[int(sysid)] = link.text
    return out


def run(args: argparse.Namespace) -> int:
    from formation.camera_bridge import CameraBridge
    from formation.camera_runner import CameraRunner, CameraStartError, parse_link_url
    from formation.scenario import load_scenario
    from mavlink_dialect.signing_keys import signing_timestamp

    if args.seed is not None and args.seed < 0:
        raise ConfigError("--seed: must be >= 0")
    links = parse_vehicles(args.vehicle)
    scenario = load_scenario(Path(args.scenario))
    for sysid in links:
        try:
            scenario.index_of(sysid)
        except KeyError:
            raise ConfigError(f"--vehicle {sysid}: {args.scenario} has no UAV {sysid}") from None
    urls = [parse_link_url(url) for url in sorted(set(links.values()))]
    speak_first = frozenset(url.text for url in urls if url.kind == "udpout")
    keys = {}
    for sysid in links:
        signing = scenario.signing(scenario.index_of(sysid))
        if signing is not None and "camera" in signing.links:
            keys[sysid] = signing.load_key()  # it loaded with the scenario: no error here
    bridge = CameraBridge(
        scenario,
        links,
        args.time_base,
        args.seed,
        speak_first,
        args.position,
        signing_keys=keys,
        signing_timestamp0=signing_timestamp(round(time.time() * 1e6)),
    )
    stats = Path(args.stats) if args.stats else None
    try:
        return CameraRunner(bridge, urls, stats).run()
    except CameraStartError as exc:
        print(f"formation camera: {exc}", file=sys.stderr)
        return EXIT_CONFIG
