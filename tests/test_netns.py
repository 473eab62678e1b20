"""Case 1 across hosts without docker: the plant and each companion in a network
namespace of its own (veth pairs on a bridge, private addresses that exist inside the
namespaces only), in lockstep -- the same truth as on loopback, byte for byte: nothing
assumes that the processes share a machine's loopback.

Root only (namespaces), skipped otherwise with the reason.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.processes import FORMATION, started
from tests.support.scenarios import scenario_dict, write_scenario

pytestmark = [
    pytest.mark.processes,
    pytest.mark.skipif(
        os.name != "posix" or os.geteuid() != 0, reason="network namespaces need root"
    ),
    pytest.mark.skipif(shutil.which("ip") is None, reason="no `ip` (iproute2) on this machine"),
]

SUBNET = "10.203.{n}.{host}"


def ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=False)
    assert done.returncode == 0, f"ip {' '.join(args)}: {done.stderr.strip()}"


@contextlib.contextmanager
def hosts(octets: dict[str, int]) -> Iterator[dict[str, tuple[str, str]]]:
    """One namespace per name, each with one address (``SUBNET``, the name's last
    octet) on a bridge that lives in a namespace of its own (so that the host's
    firewall, docker's among it, sees none of this traffic): name -> (namespace,
    address). Every namespace and link removed however the block ends."""
    tag = f"f{os.getpid() % 10000}"
    n = os.getpid() % 250
    switch = f"{tag}sw"
    made: list[str] = []
    out: dict[str, tuple[str, str]] = {}
    probe = subprocess.run(
        ["ip", "netns", "add", switch], capture_output=True, text=True, timeout=30, check=False
    )
    if probe.returncode != 0:  # root, but without the right to make namespaces here
        pytest.skip(f"cannot make a network namespace: {probe.stderr.strip()}")
    try:
        made.append(switch)
        ip("-n", switch, "link", "add", "br0", "type", "bridge")
        ip("-n", switch, "link", "set", "br0", "up")
        for i, (name, octet) in enumerate(octets.items(), start=1):
            ns = f"{tag}{name}"
            ip("netns", "add", ns)
            made.append(ns)
            ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", f"p{i}",
               "netns", switch)  # fmt: skip
            ip("-n", switch, "link", "set", f"p{i}", "master", "br0", "up")
            address = SUBNET.format(n=n, host=octet)
            ip("-n", ns, "addr", "add", f"{address}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
            ip("-n", ns, "link", "set", "lo", "up")
            out[name] = (ns, address)
        yield out
    finally:
        for ns in reversed(made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30, check=False)


def test_case1_over_network_namespaces_is_the_loopback_run(tmp_path: Path) -> None:
    sysids = [1, 2, 3, 4]
    octets = {"plant": 2} | {f"c{s}": 10 + s for s in sysids}  # companion s: .1s
    with hosts(octets) as net:
        plant_ns, plant_address = net["plant"]
        prefix = plant_address.rsplit(".", 1)[0]
        network = {"host": plant_address, "companion_host": f"{prefix}.1{{sysid}}"}
        scenario = write_scenario(
            tmp_path, scenario_dict("case1", duration_s=10.0, network=network)
        )
        run = tmp_path / "netns"
        plant_args = ["ip", "netns", "exec", plant_ns, *FORMATION, "plant", "--scenario",
                      str(scenario), "--lockstep", "--out", str(run)]  # fmt: skip
        with contextlib.ExitStack() as stack:
            plant = stack.enter_context(started(plant_args, tmp_path, "plant"))
            for s in sysids:
                args = ["ip", "netns", "exec", net[f"c{s}"][0], *FORMATION, "companion",
                        "--scenario", str(scenario), "--uav", str(s), "--lockstep",
                        "--plant-host", plant_address,
                        "--stats", str(run / f"companion-{s}.json")]  # fmt: skip
                stack.enter_context(started(args, tmp_path, f"companion-{s}"))
            assert plant.wait(300) == 0, plant.output()
    loopback = tmp_path / "loopback"
    host = subprocess.run(
        [*FORMATION, "run", str(write_scenario(tmp_path, scenario_dict("case1", duration_s=10.0),
                                               "loopback.yaml")),
         "--out", str(loopback), "--no-plots"],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert host.returncode == 0, host.stdout + host.stderr
    truth = (run / "truth.csv").read_bytes()
    assert len(truth) > 100_000
    assert truth == (loopback / "truth.csv").read_bytes()
