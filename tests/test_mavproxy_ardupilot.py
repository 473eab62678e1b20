"""MAVProxy against a real plant process whose vehicle is an emulated ArduPlane.

pymavlink (mavutil ``mode_string_v10``, ``mode_mapping``) names modes by the
HEARTBEAT's type unless its autopilot is PX4: for MAV_TYPE_FIXED_WING from
ArduPlane's table, so with ArduPlane's custom_mode (the mode number) MAVProxy
shows GUIDED, not a number, and ``mode LOITER`` switches the vehicle by name
(DO_SET_MODE with the number). A generic vehicle's PX4-style custom_mode is in
no such table: MAVProxy shows ``Mode(196608)`` for it (tests/test_real_clients.py).
"""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
import yaml

from tests.support.ports import free_udp_block
from tests.support.processes import FORMATION, started, wait_until
from tests.support.scenarios import scenario_dict, write_scenario
from tests.test_real_clients import MavProxy

pytestmark = [pytest.mark.processes, pytest.mark.clients]


def tcp_listening(url: str) -> bool:
    host, port = url.removeprefix("tcp:").rsplit(":", 1)
    try:
        socket.create_connection((host, int(port)), timeout=0.5).close()
    except OSError:
        return False
    return True


@pytest.mark.parametrize("link", ["gcs", "tcp"])
def test_mavproxy_shows_arduplane_mode_names_and_switches_to_loiter_by_name(
    tmp_path: Path, link: str
) -> None:
    """Over the ground-station link, and over the vehicle's TCP endpoint as one connects to
    ArduPilot SITL's SERIAL0 (``mavproxy.py --master tcp:127.0.0.1:5760``)."""
    vehicle = {
        "sysid": 1,
        "role": "leader",
        "companion": False,
        "autopilot": "ardupilot",
        "initial": {"pos_ned_m": [0, 0, -50], "v_m_s": 1.5},
    }
    data = scenario_dict(
        duration_s=120.0,
        vehicles=[vehicle],
        start={"armed": True, "mode": "offboard"},
        network={"serve_tcp": "ardupilot" if link == "tcp" else "none"},
    )
    scenario = write_scenario(tmp_path, data)
    gcs_port = free_udp_block(1)
    args = [*FORMATION, "plant", "--scenario", str(scenario), "--realtime"]
    args += ["--out", str(tmp_path / "run")]
    master = None
    if link == "tcp":
        master = f"tcp:127.0.0.1:{yaml.safe_load(scenario.read_text())['network']['tcp_base_port']}"
    else:
        args += ["--gcs", f"udpout:127.0.0.1:{gcs_port}"]
    with started(args, tmp_path, "plant") as plant:
        if master is not None:
            wait_until(lambda: tcp_listening(master), 15, "the plant's TCP endpoint")
        proxy = MavProxy(gcs_port, tmp_path / "mavproxy.log", master)
        try:
            proxy.expect(lambda line: "Detected vehicle 1:1" in line, 15, "the vehicle")
            proxy.expect(lambda line: "Mode GUIDED" in line, 10, "GUIDED by name")
            proxy.send("mode LOITER")
            proxy.expect(lambda line: "DO_SET_MODE: ACCEPTED" in line, 10, "the change acked")
            proxy.expect(lambda line: "Mode LOITER" in line, 10, "LOITER by name")
        finally:
            proxy.popen.kill()  # MAVProxy ignores SIGTERM and takes 15 s to leave on "exit"
            proxy.popen.wait(10)
            proxy.stop()
        assert plant.popen.poll() is None, plant.output()
