"""``formation compose``: the compose file it writes for any scenario (no engine needed;
tests/test_docker_engine.py runs them)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from formation.cli import build_parser
from formation.compose import ComposeOptions, render_compose
from formation.compose_cli import SOURCE_TREE
from formation.scenario import load_scenario, load_scenario_mapping
from tests.support.processes import FORMATION
from tests.support.scenarios import CONFIGS, scenario_dict

WITH_PROCESS_EVENTS = {"events"}
"""Scenarios whose scripted companion kills need formation run's supervisor."""


def compose(tmp: Path, scenario: Path, *flags: str) -> tuple[int, str, dict[str, Any]]:
    out = tmp / "compose.yaml"
    args = [*FORMATION, "compose", str(scenario), "--out", str(out), "--runs", str(tmp / "runs")]
    result = subprocess.run(
        [*args, *flags], capture_output=True, text=True, timeout=60, check=False
    )
    document = yaml.safe_load(out.read_text()) if result.returncode == 0 else {}
    return result.returncode, result.stdout + result.stderr, document


def write(tmp: Path, data: dict[str, Any]) -> Path:
    path = tmp / "scenario.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.parametrize(
    "config", sorted(p.stem for p in CONFIGS.glob("*.yaml") if p.stem not in WITH_PROCESS_EVENTS)
)
def test_every_scenario_gets_one_container_per_process(tmp_path: Path, config: str) -> None:
    code, output, document = compose(tmp_path, CONFIGS / f"{config}.yaml")
    assert code == 0, output
    source = load_scenario(CONFIGS / f"{config}.yaml")
    flown = load_scenario(tmp_path / "compose.scenario.yaml")
    # Only the network changed: the plant binds its container's interfaces and sends
    # each camera stream to the companion's service.
    assert flown.model_dump(exclude={"network"}) == source.model_dump(exclude={"network"})
    assert (flown.network.host, flown.network.companion_host) == ("0.0.0.0", "companion-{sysid}")
    assert flown.network.link_base_port == source.network.link_base_port
    services = document["services"]
    with_companion = [v.sysid for v in source.vehicles if v.companion]
    assert list(services) == ["plant", *(f"companion-{s}" for s in with_companion)]
    run_dir = f"/runs/{source.name}"
    assert services["plant"]["command"] == [
        "plant", "--scenario", "/formation/scenario.yaml", "--lockstep", "--out", run_dir,
    ]  # fmt: skip
    for sysid in with_companion:
        service = services[f"companion-{sysid}"]
        command = service["command"]
        assert command[:5] == ["companion", "--scenario", "/formation/scenario.yaml", "--uav",
                               str(sysid)]  # fmt: skip
        assert command[command.index("--plant-host") + 1] == "plant"
        assert command[command.index("--stats") + 1] == f"{run_dir}/companion-{sysid}.json"
        assert service["depends_on"] == ["plant"]
    for service in services.values():
        assert service["networks"] == ["formation"]
        assert "./runs:/runs" in service["volumes"]  # beside the compose file
        assert "./compose.scenario.yaml:/formation/scenario.yaml:ro" in service["volumes"]
        assert service["init"] is True
        assert service["user"] == "${FORMATION_UID:-1000}:${FORMATION_GID:-1000}"
        args = build_parser().parse_args(service["command"])  # flags the CLI has
        assert args.command in {"plant", "companion"}
        assert args.scenario == "/formation/scenario.yaml"
        assert args.lockstep if args.command == "plant" else args.lockstep_flag
    companion = build_parser().parse_args(services[f"companion-{with_companion[0]}"]["command"])
    assert companion.camera_host == "0.0.0.0"  # its container's address may change
    assert document["networks"] == {"formation": {}}
    assert (tmp_path / "runs").is_dir()  # made here, not by docker as root


def test_restart_policies_come_from_the_scenarios_supervision(tmp_path: Path) -> None:
    cases = [({"restart": "never"}, "no"), ({"restart": "on_failure", "max_restarts": 2},
             "on-failure:2"), ({"restart": "on_failure", "max_restarts": 0}, "no")]  # fmt: skip
    for supervision, policy in cases:
        path = write(tmp_path, scenario_dict("case1", supervision=supervision))
        code, output, document = compose(tmp_path, path)
        assert code == 0, output
        services = document["services"]
        assert services["plant"]["restart"] == "no"
        assert {services[f"companion-{s}"]["restart"] for s in (1, 2, 3, 4)} == {policy}


def test_clock_overrides_and_the_ground_station_port(tmp_path: Path) -> None:
    flags = ("--realtime", "--gcs-port", "14551", "--duration", "12", "--seed", "3")
    code, output, document = compose(tmp_path, CONFIGS / "case1.yaml", *flags)
    assert code == 0, output
    plant = document["services"]["plant"]
    assert "--realtime" in plant["command"] and "--lockstep" not in plant["command"]
    assert plant["command"][-2:] == ["--gcs", "udpout:host.docker.internal:14551"]
    assert plant["extra_hosts"] == ["host.docker.internal:host-gateway"]
    assert "--realtime" in document["services"]["companion-2"]["command"]
    flown = load_scenario(tmp_path / "compose.scenario.yaml")
    assert (flown.duration_s, flown.seed) == (12.0, 3)
    header = (tmp_path / "compose.yaml").read_text().splitlines()[0]
    assert "--gcs-port 14551 --realtime --seed 3 --duration 12`" in header


def test_the_camera_as_a_container_of_its_own(tmp_path: Path) -> None:
    code, output, document = compose(tmp_path, CONFIGS / "case1.yaml", "--camera-process")
    assert code == 0, output
    flown = load_scenario(tmp_path / "compose.scenario.yaml")
    assert not flown.camera.enabled  # the plant's camera is off
    assert flown.network.serve_tcp == "all"
    camera = document["services"]["camera"]
    args = build_parser().parse_args(camera["command"])
    assert args.command == "camera"
    assert args.vehicle == [f"{s}=tcp:plant:{5760 + 10 * i}" for i, s in enumerate((1, 2, 3, 4))]
    assert args.stats == "/runs/case1/camera.json"
    assert camera["depends_on"] == ["plant"]
    for i in range(4):
        assert flown.tcp_port(i) == 5760 + 10 * i


def test_what_compose_cannot_do_is_refused_in_one_line(tmp_path: Path) -> None:
    kill = {"t_s": 5.0, "uav": 2, "kind": "companion_kill"}
    with_host = scenario_dict("case1")
    with_host["vehicles"][1]["camera_host"] = "127.0.0.1"
    pinned = scenario_dict("case1")
    pinned["vehicles"][2]["companion_address"] = "127.0.0.1:40001"
    key = tmp_path / "key"
    key.write_text("00" * 32)
    key.chmod(0o600)
    refused = {
        "events[0]: companion_kill needs formation run's supervisor": scenario_dict(
            "case1", events=[kill]
        ),
        "vehicles[1].camera_host": with_host,
        "signing.key_file": scenario_dict(
            "case1", vehicle_defaults={"signing": {"key_file": str(key)}}
        ),
        "vehicles[2].companion_address: formation compose cannot fly it": pinned,
    }
    for said, data in refused.items():
        code, output, _ = compose(tmp_path, write(tmp_path, data))
        assert code == 2, output
        lines = output.strip().splitlines()
        assert len(lines) == 1 and said in lines[0], output
    malformed = tmp_path / "malformed.yaml"
    malformed.write_text(f"base: {CONFIGS / 'case1.yaml'}\nname: x\nevents: 5\n")
    code, output, _ = compose(tmp_path, malformed)
    assert code == 2 and output.strip().endswith("events: Input should be a valid tuple"), output
    valid = tmp_path / "valid.yaml"
    valid.write_text(f"base: {CONFIGS / 'case1.yaml'}\nname: x\n")
    own = subprocess.run(
        [*FORMATION, "compose", str(valid), "--out", str(valid)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert own.returncode == 2 and "is the scenario itself" in own.stderr, own.stderr
    assert valid.read_text().startswith("base:")  # not overwritten
    unwritable = subprocess.run(
        [*FORMATION, "compose", str(CONFIGS / "case1.yaml"), "--out", "/proc/no/compose.yaml"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert unwritable.returncode == 2
    assert len(unwritable.stderr.strip().splitlines()) == 1, unwritable.stderr
    code, output, _ = compose(tmp_path, CONFIGS / "case1.yaml", "--gcs-port", "70000")
    assert code == 2 and "--gcs-port 70000" in output, output
    code, output, _ = compose(tmp_path, tmp_path / "missing.yaml")
    assert code == 2 and len(output.strip().splitlines()) == 1, output


def test_a_signing_key_from_the_environment_is_passed_into_every_container(
    tmp_path: Path,
) -> None:
    data = scenario_dict("case1", vehicle_defaults={"signing": {"key_env": "FORMATION_KEY"}})
    code, output, document = compose(tmp_path, write(tmp_path, data))
    assert code == 0, output
    for service in document["services"].values():
        assert service["environment"] == ["FORMATION_KEY"]  # the name, never the key


def test_the_checked_in_compose_file_is_what_formation_compose_writes(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """docker/compose.yaml: `formation compose configs/case1-compose.yaml --out
    docker/compose.yaml`, run in the source tree."""
    monkeypatch.chdir(SOURCE_TREE)
    out = Path("docker/compose.yaml")
    options = ComposeOptions(runs_dir=Path("runs"), build_context=SOURCE_TREE)
    files = render_compose(Path("configs/case1-compose.yaml"), out, options, flags=f" --out {out}")
    assert out.read_text() == files.compose, "regenerate it with the command in its header"
    scenario = Path("docker/compose.scenario.yaml").read_text()
    assert scenario == files.scenario
    network = {"host": "0.0.0.0", "companion_host": "companion-{sysid}"}
    source = load_scenario_mapping(Path("configs/case1-compose.yaml"))  # base: merged in
    assert yaml.safe_load(scenario) == json.loads(json.dumps({**source, "network": network}))
