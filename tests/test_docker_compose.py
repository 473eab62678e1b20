"""docker/compose.yaml: validated here (no Docker engine), command by command."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from formation.cli import build_parser
from formation.scenario import companion_config, load_scenario, plant_config

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
SERVICES: dict[str, Any] = COMPOSE["services"]


def parsed(service: str) -> Any:
    return build_parser().parse_args([str(a) for a in SERVICES[service]["command"]])


def test_every_command_is_a_valid_formation_command() -> None:
    for name in SERVICES:
        args = parsed(name)
        assert args.command == ("plant" if name == "plant" else "companion"), name
        assert (ROOT / args.scenario).exists(), name


def test_one_companion_per_uav_of_the_scenario_reaching_the_plant_by_name() -> None:
    scenario = load_scenario(ROOT / parsed("plant").scenario)
    expected = {v.sysid for v in scenario.vehicles if v.companion}
    companions = {name: parsed(name) for name in SERVICES if name != "plant"}
    assert {args.uav for args in companions.values()} == expected
    for name, args in companions.items():
        assert name == f"companion-{args.uav}"
        assert args.plant_host == "plant"
        assert args.lockstep_flag is True
        config = companion_config(scenario, args.uav, lockstep=True)
        assert config.network.camera_listen.host == name  # the plant sends its frames there
        run_dir = Path(parsed("plant").out)
        assert Path(args.stats).parent == run_dir


def test_the_plant_binds_every_interface_and_sends_frames_to_the_companions() -> None:
    scenario = load_scenario(ROOT / parsed("plant").scenario)
    config = plant_config(scenario)
    assert {v.link.host for v in config.vehicles} == {"0.0.0.0"}
    assert [v.camera_to.host for v in config.vehicles] == [
        f"companion-{v.sysid}" for v in config.vehicles
    ]


def test_the_image_installs_the_project_and_the_volume_keeps_runs() -> None:
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    copied = re.findall(r"^COPY (\S+)", dockerfile, flags=re.MULTILINE)
    for path in copied:
        assert (ROOT / path).exists(), path
    assert "pip install" in dockerfile
    assert 'ENTRYPOINT ["formation"]' in dockerfile
    for name, service in SERVICES.items():
        assert "../runs:/app/runs" in service["volumes"], name  # merged from x-companion
        assert service["build"] == {"context": "..", "dockerfile": "docker/Dockerfile"}, name
