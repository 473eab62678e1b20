"""``formation companion --config``: the flight code alone, next to a scripted autopilot."""

from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from mavlink_dialect.modes import MainMode, base_mode, custom_mode
from tests.support.mavlink_client import connected, mavlink, wait_for
from tests.support.ports import free_udp_block
from tests.support.processes import FORMATION, started

pytestmark = pytest.mark.processes


def leader_config(autopilot_port: int, camera_port: int) -> dict[str, Any]:
    return {
        "sysid": 1,
        "role": "leader",
        "path": {
            "x_of_t": {"poly": [0.0, 1.0]},
            "y_of_x": {"poly": [0.0]},
            "z_of_x": {"poly": [-10.0]},
        },
        "lockstep": True,
        "network": {
            "autopilot": {"host": "127.0.0.1", "port": autopilot_port},
            "camera_listen": {"host": "127.0.0.1", "port": camera_port},
        },
    }


def test_a_companion_alone_answers_its_autopilot_step_by_step(tmp_path: Path) -> None:
    port = free_udp_block(2)
    config = tmp_path / "companion.yaml"
    config.write_text(yaml.safe_dump(leader_config(port, port + 1)))
    stats = tmp_path / "stats.json"
    args = [*FORMATION, "companion", "--config", str(config), "--stats", str(stats)]
    with connected(f"udpin:127.0.0.1:{port}", 1, 1) as autopilot, started(args, tmp_path, "c") as c:
        beat = wait_for(autopilot, "HEARTBEAT", 30)
        assert (beat.get_srcSystem(), beat.get_srcComponent()) == (1, 191)
        assert beat.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        mode = (base_mode(True, MainMode.OFFBOARD), custom_mode(MainMode.OFFBOARD))
        stamps = []
        for k in range(20):
            ms = 10 * k
            autopilot.mav.heartbeat_send(1, 0, *mode, 4)
            autopilot.mav.local_position_ned_send(ms, 0.01 * k, 0.0, -10.0, 1.0, 0.0, 0.0)
            autopilot.mav.attitude_send(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            setpoint = wait_for(autopilot, "SET_POSITION_TARGET_LOCAL_NED", 10)
            stamps.append(setpoint.time_boot_ms)
            status = wait_for(autopilot, "FORMATION_STATUS", 10)
            assert status.state == mavlink.FORMATION_STATE_LEADER
        assert stamps == [10 * k for k in range(20)]
        c.signal(signal.SIGTERM)
        assert c.wait(10) == 0
    counters = json.loads(stats.read_text())
    assert counters["setpoints_sent"] == 20
    assert counters["commands_sent"] == 0  # the vehicle was in offboard and armed already


def test_a_bad_companion_config_is_one_line(tmp_path: Path) -> None:
    data = leader_config(1, 2)
    del data["path"]
    config = tmp_path / "companion.yaml"
    config.write_text(yaml.safe_dump(data))
    result = subprocess.run(
        [*FORMATION, "companion", "--config", str(config)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert result.returncode == 2
    assert result.stderr == f"formation companion: {config}: a leader needs a path\n"
