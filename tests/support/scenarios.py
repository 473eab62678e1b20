"""Scenario files for tests: a paper case with its own ports and any changes."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from formation.scenario import load_scenario_mapping
from tests.support.ports import free_port_block

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def scenario_dict(base: str = "case1", **changes: Any) -> dict[str, Any]:
    """``configs/<base>.yaml`` (its own ``base:`` merged in) with top-level keys replaced
    or, for mappings, merged."""
    data = load_scenario_mapping(CONFIGS / f"{base}.yaml")
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            merged = copy.deepcopy(data[key])
            merged.update(value)
            data[key] = merged
        else:
            data[key] = value
    return data


def write_scenario(directory: Path, data: dict[str, Any], name: str = "scenario.yaml") -> Path:
    """Write ``data`` with a fresh block of free ports for its links, cameras and TCP
    endpoints (an ``ardupilot`` vehicle serves one: 5760 + 10 i would collide)."""
    data = copy.deepcopy(data)
    count = len(data["vehicles"])
    base = free_port_block(3 * count)
    network = dict(data.get("network") or {})
    network.update(link_base_port=base, camera_base_port=base + count)
    if "tcp_base_port" not in network:  # a test that chose its TCP ports keeps them
        network.update(tcp_base_port=base + 2 * count, tcp_port_step=1)
    data["network"] = network
    path = directory / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def ports_of(path: Path) -> tuple[int, int]:
    """(link base port, camera base port) of a written scenario."""
    network = yaml.safe_load(path.read_text())["network"]
    return int(network["link_base_port"]), int(network["camera_base_port"])
