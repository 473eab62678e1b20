"""``formation compose``: a docker compose file for any scenario.

One container per process: the plant (service ``plant``) and one companion per UAV
that has one (service ``companion-<sysid>``), all on one network of their own, so that
service names are host names. The plant binds every interface of its container and
sends each UAV's camera packets to ``companion-<sysid>``; each companion sends to the
plant with ``--plant-host plant``. Everything runs from one image (``docker/Dockerfile``).

What is written, and why:

* **the scenario as the containers fly it** beside the compose file
  (``<compose stem>.scenario.yaml``): the scenario with its ``base:`` merged in, the
  command line's overrides applied, and only its network changed (``host: 0.0.0.0``,
  ``companion_host: companion-{sysid}``; each companion listens on every interface of
  its container, ``--camera-host 0.0.0.0``, since its address may change when it
  restarts or reconnects, and the plant looks the names up again). The containers
  read it from a read-only bind mount; nothing in it depends on the machine that wrote
  it, so a checked-in compose file stays the same wherever it is generated.
* **the run directory on a bind mount**: the host's ``--runs`` folder is ``/runs`` in
  every container and the run goes to ``/runs/<scenario name>``; ``formation report``
  reads it on the host afterwards.
* **restart policies from ``supervision``**: ``never`` is ``restart: "no"``;
  ``on_failure`` is docker's ``on-failure:<max_restarts>``. Docker restarts a crashed
  container after its own back-off (100 ms, doubling), not after ``restart_delay_s``,
  and never one stopped by ``docker stop``/``docker kill``: that one comes back with
  ``docker compose start`` (README, "Docker and multiple hosts").
* **the ground station**: ``--gcs-port PORT`` makes the plant send its ground-station
  link to that port of the docker host (``host.docker.internal``, Docker's host gateway),
  where QGroundControl, MAVProxy or MAVSDK listen as they do for PX4 SITL (UDP 14550);
  their replies come back on the same flow, so nothing is published.
* **the camera as a container** (``--camera-process``): ``formation camera``, the
  plant's camera model as a process of its own (as beside a real fleet), reading every
  vehicle's link on the TCP endpoint the plant then serves for each (``serve_tcp:
  all``) and sending the camera packets to ``companion-<sysid>``; the plant's own
  camera is off.
* **a healthcheck on the plant**: healthy while it writes its MAVLink log, so a stalled
  plant shows in ``docker ps``. The companions wait for the plant's container only
  (a lockstep plant does not step until it has heard them all).
* ``init: true``: a process that is PID 1 ignores SIGTERM without a handler of its own;
  docker's init forwards it, and ``compose down`` stops every process in order.
* the containers run as ``${FORMATION_UID:-1000}:${FORMATION_GID:-1000}`` (the image's
  own user by default): set them to your own ids when your host user is not 1000, so
  that the run directory stays yours.

Refused, with a one-line reason: scripted companion kills and restarts (they need
``formation run``'s supervisor: in compose, kill the container instead), per-vehicle
``camera_host`` (a companion is reached by its service name), signing keys in files
(the containers' user cannot read a 0600 key of the host's; give the key through
``key_env``, passed into the containers from the environment of ``docker compose``),
and ``companion_address`` (the companions here send from an ephemeral port, which
that link refuses).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from formation.config_loading import ConfigError, validate
from formation.scenario import OVERRIDE_FLAGS, Scenario, load_scenario_mapping

RUNS_IN_CONTAINER = "/runs"
SCENARIO_IN_CONTAINER = "/formation/scenario.yaml"
PLANT_SERVICE = "plant"
CAMERA_SERVICE = "camera"
NETWORK = "formation"
HOST_GATEWAY = "host.docker.internal"
CONTAINER_USER = "${FORMATION_UID:-1000}:${FORMATION_GID:-1000}"
BASE_IMAGE = "${FORMATION_BASE_IMAGE:-python:3.11-slim}"
"""What the image builds on: Docker Hub's Python, or (no registry) the one
``docker/base-image.sh`` builds, given as ``FORMATION_BASE_IMAGE``."""
HEALTH_STALE_S = 5.0
"""The plant is unhealthy when its MAVLink log has not grown for this long."""
PROCESS_EVENTS = ("companion_kill", "companion_restart")


def project_name(scenario_name: str) -> str:
    """A compose project name for a scenario: lower case letters, digits, ``-`` and
    ``_``, starting with a letter or digit (both compose tools accept it)."""
    name = re.sub(r"[^a-z0-9_-]", "-", scenario_name.lower()).lstrip("-_")
    return name or "formation"


def companion_service(sysid: int) -> str:
    return f"companion-{sysid}"


@dataclass(frozen=True)
class ComposeOptions:
    image: str = "formation-sitl"
    runs_dir: Path = Path("runs")
    """The host folder the run directory goes into (bind-mounted at ``/runs``)."""
    lockstep: bool = True
    gcs_port: int | None = None
    """Send the ground-station link to this UDP port of the docker host."""
    build_context: Path | None = None
    """The project's source tree: with it, the compose file can build the image."""
    camera_process: bool = False
    """The camera as a container of its own (``formation camera``, as beside a real
    fleet): the plant's camera off, every vehicle's link served on TCP for it."""


def container_scenario(
    data: dict[str, Any], where: str, camera_process: bool = False
) -> dict[str, Any]:
    """The scenario mapping as the containers fly it (only its network changed, and with
    ``camera_process`` the plant's camera off and every link served on TCP), after
    refusing what compose cannot do."""
    for i, event in enumerate(data.get("events") or ()):
        if isinstance(event, dict) and event.get("kind") in PROCESS_EVENTS:
            raise ConfigError(
                f"{where}: events[{i}]: {event['kind']} needs formation run's supervisor; "
                "in compose, kill or stop the companion's container instead"
            )
    for i, vehicle in enumerate(data.get("vehicles") or ()):
        if isinstance(vehicle, dict) and vehicle.get("camera_host"):
            raise ConfigError(
                f"{where}: vehicles[{i}].camera_host: in compose each companion is reached "
                "by its service name (companion-<sysid>); remove it"
            )
    out = dict(data)
    network = dict(out.get("network") or {})
    network.update(host="0.0.0.0", companion_host="companion-{sysid}")
    if camera_process:
        network["serve_tcp"] = "all"
        out["camera"] = {**(out.get("camera") or {}), "enabled": False}
    out["network"] = network
    return out


def _signing_env(scenario: Scenario, where: str) -> list[str]:
    """Environment variables that carry signing keys into the containers."""
    names: list[str] = []
    configs = [scenario.vehicle_defaults.signing, *(v.signing for v in scenario.vehicles)]
    for signing in configs:
        if signing is None:
            continue
        if signing.key_file is not None:
            raise ConfigError(
                f"{where}: signing.key_file: a container cannot read the host's 0600 key "
                "file; use signing.key_env and set it where docker compose runs"
            )
        if signing.key_env is not None and signing.key_env not in names:
            names.append(signing.key_env)
    return names


def _relative(target: Path, start: Path) -> str:
    """``target`` as a compose file in ``start`` names it (compose resolves paths
    against the file's own folder)."""
    text = os.path.relpath(target.resolve(), start.resolve())
    return text if text.startswith((".", "/")) else f"./{text}"


def compose_document(
    scenario: Scenario, options: ComposeOptions, compose_dir: Path, scenario_file: Path
) -> dict[str, Any]:
    """The compose file, as a mapping, for ``scenario`` (already in its container form);
    ``scenario_file`` is where that form is written, ``compose_dir`` the compose file's
    folder."""
    where = scenario.name
    run_dir = f"{RUNS_IN_CONTAINER}/{scenario.name}"
    clock = "--lockstep" if options.lockstep else "--realtime"
    volumes = [
        f"{_relative(options.runs_dir, compose_dir)}:{RUNS_IN_CONTAINER}",
        f"{_relative(scenario_file, compose_dir)}:{SCENARIO_IN_CONTAINER}:ro",
    ]
    common: dict[str, Any] = {"image": options.image}
    if options.build_context is not None:
        common["build"] = {
            "context": _relative(options.build_context, compose_dir),
            "dockerfile": "docker/Dockerfile",
            "args": {"BASE_IMAGE": BASE_IMAGE},
        }
    common.update(user=CONTAINER_USER, init=True, volumes=volumes, networks=[NETWORK])
    env = _signing_env(scenario, where)
    if env:
        common["environment"] = env
    plant_command = ["plant", "--scenario", SCENARIO_IN_CONTAINER, clock, "--out", run_dir]
    plant: dict[str, Any] = {**common, "command": plant_command, "restart": "no"}
    if options.gcs_port is not None:
        plant_command += ["--gcs", f"udpout:{HOST_GATEWAY}:{options.gcs_port}"]
        plant["extra_hosts"] = [f"{HOST_GATEWAY}:host-gateway"]
    log = f"{run_dir}/telemetry.tlog"
    check = (
        "import os, sys, time; "
        f"sys.exit(time.time() - os.stat({log!r}).st_mtime > {HEALTH_STALE_S:g})"
    )
    plant["healthcheck"] = {
        "test": ["CMD", "python3", "-c", check],
        "interval": "5s",
        "timeout": "3s",
        "retries": 3,
        "start_period": f"{scenario.lockstep.startup_timeout_s + 30:g}s",
    }
    services: dict[str, Any] = {PLANT_SERVICE: plant}
    supervision = scenario.supervision
    restart = (
        f"on-failure:{supervision.max_restarts}"
        if supervision.restart == "on_failure" and supervision.max_restarts > 0
        else "no"
    )
    for vehicle in scenario.vehicles:
        if not vehicle.companion:
            continue
        sysid = str(vehicle.sysid)
        command = ["companion", "--scenario", SCENARIO_IN_CONTAINER, "--uav", sysid, clock]
        command += ["--plant-host", PLANT_SERVICE, "--camera-host", "0.0.0.0"]
        command += ["--stats", f"{run_dir}/companion-{sysid}.json"]
        services[companion_service(vehicle.sysid)] = {
            **common,
            "command": command,
            "restart": restart,
            "depends_on": [PLANT_SERVICE],
        }
    if options.camera_process:
        command = ["camera", "--scenario", SCENARIO_IN_CONTAINER]
        for i, vehicle in enumerate(scenario.vehicles):
            command += ["--vehicle", f"{vehicle.sysid}=tcp:{PLANT_SERVICE}:{scenario.tcp_port(i)}"]
        command += ["--stats", f"{run_dir}/camera.json"]
        services[CAMERA_SERVICE] = {
            **common,
            "command": command,
            "restart": restart,
            "depends_on": [PLANT_SERVICE],
        }
    return {"services": services, "networks": {NETWORK: {}}}


HEADER = """\
# Generated by `formation compose {source}{flags}`: do not edit, generate it again.
# {description}
#   mkdir -p {runs}   # as yourself; FORMATION_UID/GID=$(id -u)/$(id -g) if you are not uid 1000
#   docker compose -p {project} -f {compose} up -d{build}
#   docker wait $(docker compose -p {project} -f {compose} ps -q plant)   # the run's end
#   docker compose -p {project} -f {compose} down     # the companions write their records
#   formation report {runs}/{name}    # metrics.json and plots, on the host
# (`docker-compose` where the engine has the older tool. Not `up --exit-code-from plant`
# with restart policies: it stops everything when any container exits.) One container
# per process; the plant sends camera packets to companion-<sysid>, the companions
# reach it as `plant`. The scenario the containers fly: {scenario_file}
"""


@dataclass(frozen=True)
class ComposeFiles:
    compose: str
    """The compose file's text."""
    scenario: str
    """The container scenario's text, written beside it."""
    scenario_file: Path
    parsed: Scenario


def render_compose(
    scenario_path: Path,
    out: Path,
    options: ComposeOptions,
    overrides: dict[str, Any] | None = None,
    flags: str = "",
) -> ComposeFiles:
    """The compose file ``out`` and the container scenario beside it, as text (paths
    in them relative to ``out``'s folder; the header names the paths as given)."""
    data = load_scenario_mapping(scenario_path)
    data.update(overrides or {})
    given = {key: OVERRIDE_FLAGS.get(key, key) for key in overrides or {}}
    given_scenario = validate(Scenario, data, str(scenario_path), given)  # before it is changed
    given_scenario.refuse_companion_addresses("formation compose", str(scenario_path))
    data = container_scenario(data, str(scenario_path), options.camera_process)
    scenario = validate(Scenario, data, str(scenario_path), given)
    scenario_file = out.with_name(f"{out.stem}.scenario.yaml")
    for written in (out, scenario_file):
        if written.resolve() == scenario_path.resolve():
            raise ConfigError(f"{written}: is the scenario itself; choose another --out")
    document = compose_document(scenario, options, out.parent, scenario_file)
    header = HEADER.format(
        source=scenario_path,
        flags=flags,
        description=scenario.description or scenario.name,
        project=project_name(scenario.name),
        compose=out,
        build=" --build" if options.build_context is not None else "",
        runs=options.runs_dir,
        name=scenario.name,
        scenario_file=scenario_file.name,
    )
    scenario_text = f"# The scenario {out.name} flies (generated from {scenario_path}).\n"
    return ComposeFiles(
        compose=header + yaml.dump(document, Dumper=_NoAliases, sort_keys=False, width=100),
        scenario=scenario_text + yaml.safe_dump(data, sort_keys=False),
        scenario_file=scenario_file,
        parsed=scenario,
    )


def write_compose(
    scenario_path: Path,
    out: Path,
    options: ComposeOptions,
    overrides: dict[str, Any] | None = None,
    flags: str = "",
) -> ComposeFiles:
    """Write the compose file ``out`` and the container scenario beside it; create the
    run folder, so that docker does not (it would, as root, and the containers' user
    could not write there)."""
    files = render_compose(scenario_path, out, options, overrides, flags)
    for folder in (out.parent, options.runs_dir):
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{folder}: cannot create: {exc.strerror}") from None
    for path, text in ((files.scenario_file, files.scenario), (out, files.compose)):
        partial = path.with_name(f"{path.name}.partial")
        try:  # each whole or not at all: the scenario first, the compose file last
            partial.write_text(text)
            os.replace(partial, path)
        except OSError as exc:
            partial.unlink(missing_ok=True)
            raise ConfigError(f"{path}: cannot write: {exc.strerror}") from None
    return files


class _NoAliases(yaml.SafeDumper):
    """Every service spelt out in full (no ``&id001`` anchors for shared settings)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True
