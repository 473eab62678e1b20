"""What a companion process loads: it runs on small computers (issue 11).

Checked without timing anything (machines here pause at random): the modules a
companion imports -- no scipy, no filterpy, no simulator (with ``--scenario``, only the
plant's configuration models, to validate the scenario) -- and its resident memory once
imported, with a generous bound; and a companion process's and a worker's start-up and
peak memory from their own stats, with generous bounds. Import time and memory are measured by
``formation bench``; here a fresh interpreter imports what ``formation companion``
runs and reports ``sys.modules`` and VmRSS.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.processes import FORMATION, started, wait_until
from tests.support.scenarios import ports_of, scenario_dict, write_scenario

PROBE = """
import json, sys
import companion.runner, companion.core, companion.outputs.ardupilot, companion.outputs.px4
import formation.cli  # what `formation companion --scenario` runs, and loads
from formation.scenario import companion_config, load_scenario
from companion.config import CompanionConfig
from companion.core import CompanionCore
config = CompanionConfig.model_validate(
    {"sysid": 2, "role": "follower", "reference_sysid": 1, "lockstep": True}
)
CompanionCore(config)
rss_kb = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmRSS"))
print(json.dumps({"modules": sorted(sys.modules), "rss_kb": rss_kb}))
"""

RSS_BOUND_MB = 90.0
"""Generous: about 45 MB measured with the project's bytecode compiled (``make``
compiles it; without it the generated dialect alone is compiled again by every process,
~80 MB that stay resident)."""


def probe() -> dict[str, object]:
    result = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, check=True, timeout=120
    )
    data: dict[str, object] = json.loads(result.stdout)
    return data


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_a_companion_loads_no_scipy_filterpy_or_simulator_and_stays_small() -> None:
    data = probe()
    modules = data["modules"]
    assert isinstance(modules, list)
    heavy = ("scipy", "filterpy", "matplotlib", "cvxpy")
    assert [m for m in modules if m.split(".")[0] in heavy] == []
    # `--scenario` validates the whole scenario, so the plant's configuration models
    # (pydantic: config, events, impairment) load; the simulator itself does not
    plant = sorted(m for m in modules if m.split(".")[0] == "sitl_plant")
    assert set(plant) <= {"sitl_plant", "sitl_plant.config", "sitl_plant.events"} | {
        "sitl_plant.impairment"
    }, plant
    assert not [m for m in modules if m.startswith("formation.") and "latency" in m]
    rss_kb = data["rss_kb"]
    assert isinstance(rss_kb, int)
    assert rss_kb / 1024 < RSS_BOUND_MB


START_BOUND_S = 20.0
"""Generous: a companion is ready (its first datagram out) in 0.3-0.8 s here; the bound
only catches a start that went badly wrong (e.g. every process compiling the dialect
again, or an import of the simulator), not the machine's pauses."""


@pytest.mark.processes
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_a_companion_and_a_worker_start_soon_and_stay_small(tmp_path: Path) -> None:
    # Both say hello to their autopilot (the plant's link ports, here plain sockets) at
    # once; their stats give the process's start to that first datagram and its peak.
    path = write_scenario(tmp_path, scenario_dict("case1"))
    link_base, _ = ports_of(path)
    sockets = {}
    for sysid in (1, 2, 3, 4):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", link_base + sysid - 1))
        sock.settimeout(0.05)
        sockets[sysid] = sock
    alone = [*FORMATION, "companion", "--scenario", str(path), "--uav", "2"]
    alone += ["--stats", str(tmp_path / "companion-2.json")]
    worker = [*FORMATION, "companion", "--scenario", str(path), "--uavs", "1", "3", "4"]
    worker += ["--stats", str(tmp_path / "companion-{sysid}.json")]
    try:
        with started(alone, tmp_path, "alone") as a, started(worker, tmp_path, "worker") as w:
            for sysid, sock in sockets.items():
                wait_until(lambda s=sock: _heard(s), 60, f"UAV {sysid}'s companion")
            a.signal(signal.SIGTERM)
            w.signal(signal.SIGTERM)
            assert (a.wait(30), w.wait(30)) == (0, 0), a.output() + w.output()
    finally:
        for sock in sockets.values():
            sock.close()
    for sysid in (1, 2, 3, 4):
        process = json.loads((tmp_path / f"companion-{sysid}.json").read_text())["process"]
        assert 0.0 < process["ready_s"] < START_BOUND_S, (sysid, process)
        # one process per UAV or three in one: each process stays under the bound
        assert process["peak_resident_kb"] / 1024 < RSS_BOUND_MB, (sysid, process)


def _heard(sock: socket.socket) -> bool:
    try:
        return bool(sock.recv(2048))
    except TimeoutError:
        return False
