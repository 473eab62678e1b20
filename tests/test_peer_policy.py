"""Issue 14: whom a vehicle's UDP link takes for its companion (sitl_plant/peer_policy.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl_plant.peer_policy import CompanionAddress

COMPANION, OTHER = ("127.0.0.1", 40001), ("127.0.0.1", 40999)


def test_unsigned_the_first_sender_holds_the_link_until_it_is_silent_for_the_timeout() -> None:
    link = CompanionAddress(signed=False, silence_s=1.0)
    assert link.admits(OTHER, 0.0)  # nobody yet: the first one speaks for the companion
    link.heard(COMPANION, 0.5)
    assert link.admits(COMPANION, 0.6)
    assert not link.admits(OTHER, 0.6)
    assert not link.admits(OTHER, 1.49)
    assert link.admits(OTHER, 1.5)  # silent for the setpoint timeout: a restarted one
    link.heard(OTHER, 1.5)
    assert not link.admits(COMPANION, 1.6) and link.address == OTHER


def test_a_companion_known_dead_is_replaced_at_once() -> None:
    link = CompanionAddress(signed=False, silence_s=1.0)
    link.heard(COMPANION, 5.0)
    link.forget()
    assert link.admits(OTHER, 5.01)


def test_signed_every_sender_is_looked_at_the_signature_decides() -> None:
    link = CompanionAddress(signed=True, silence_s=1.0)
    link.heard(COMPANION, 0.5)
    assert link.admits(OTHER, 0.6)  # its frames are refused unless validly signed
    link.heard(OTHER, 0.7)  # a validly signed frame from a new port: the companion moved
    assert link.address == OTHER


def test_a_configured_address_is_the_only_one_from_the_start_and_for_good() -> None:
    for signed in (False, True):
        link = CompanionAddress(signed=signed, silence_s=1.0, configured=COMPANION)
        assert link.address == COMPANION
        assert not link.admits(OTHER, 0.0)  # not even the first sender
        assert link.admits(COMPANION, 0.0)
        link.heard(COMPANION, 0.5)
        assert not link.admits(OTHER, 10.0)  # however long the companion is silent
        link.forget()  # it died: the next one must come from the same address
        assert not link.admits(OTHER, 10.0) and link.admits(COMPANION, 10.0)
        assert link.address == COMPANION


def test_a_scenario_names_a_companion_address_as_host_port() -> None:
    from formation.config_loading import ConfigError, validate
    from formation.scenario import Scenario, plant_config
    from tests.support.scenarios import scenario_dict

    data = scenario_dict("case1")
    data["vehicles"][2]["companion_address"] = "uav3-companion:14541"
    vehicles = plant_config(validate(Scenario, data, "s.yaml")).vehicles
    assert vehicles[2].companion_address is not None
    assert (vehicles[2].companion_address.host, vehicles[2].companion_address.port) == (
        "uav3-companion",
        14541,
    )
    assert vehicles[1].companion_address is None
    for bad, problem in (("14541", "expected HOST:PORT, got '14541'"), ("h:0", "port")):
        data["vehicles"][2]["companion_address"] = bad
        with pytest.raises(ConfigError, match=problem) as error:
            validate(Scenario, data, "s.yaml")
        assert "vehicles[2].companion_address" in str(error.value)


def test_a_dead_companions_configured_address_is_its_restarts_too(tmp_path: Path) -> None:
    """Supervision says the companion died: what still comes from a learnt address is
    the dead one's (muted), but a configured address is the only one a restart can use."""
    from formation.config_loading import validate
    from formation.scenario import Scenario, plant_config
    from sitl_plant.runner import PlantRunner
    from tests.support.scenarios import scenario_dict

    data = scenario_dict("case1")
    data["vehicles"][2]["companion_address"] = "127.0.0.1:40001"
    runner = PlantRunner(plant_config(validate(Scenario, data, "s.yaml")), tmp_path, True)
    for index in (1, 2):
        runner.peers[index] = runner.companion_addresses[index].address = COMPANION
        runner._control(["died", str(index + 1)])
    assert runner._dead_peers == {1: COMPANION}
    assert runner.companion_addresses[2].admits(COMPANION, 0.0)
    assert not runner.companion_addresses[2].admits(OTHER, 100.0)


def test_a_configured_address_not_resolved_yet_admits_nothing_and_moves_when_looked_up() -> None:
    link = CompanionAddress(signed=False, silence_s=1.0, pinned=True)
    assert not link.admits(COMPANION, 0.0) and not link.admits(OTHER, 10.0)
    assert not link.admits_host("127.0.0.1")
    link.configure(COMPANION)
    assert link.admits(COMPANION, 0.0) and not link.admits(OTHER, 10.0)
    assert link.admits_host("127.0.0.1") and not link.admits_host("127.0.0.2")
    moved = ("172.18.0.9", COMPANION[1])
    link.configure(moved)  # its name resolved elsewhere
    assert link.address == moved
    assert link.admits(moved, 1.0) and not link.admits(COMPANION, 1.0)
    assert not link.admits_host("127.0.0.1")
    learnt = CompanionAddress(signed=False, silence_s=1.0)
    assert learnt.admits_host("192.0.2.1")  # no configured address: any TCP client


class Dns:
    def __init__(self, table: dict[str, str]) -> None:
        self.table = table

    def __call__(self, host: str) -> str:
        if host not in self.table:
            raise OSError(f"{host}: name unknown")
        return self.table[host]


class Clock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def test_the_plant_looks_a_configured_companion_name_up_every_second(tmp_path: Path) -> None:
    """A name that does not resolve at start (its container not up yet) is no error: the
    link takes nothing until it resolves, then that address, and follows it when it
    moves; a failed look-up keeps the last address. Telemetry goes there from the start
    (the companion need not speak first)."""
    from formation.config_loading import validate
    from formation.scenario import Scenario, plant_config
    from sitl_plant.runner import PlantRunner
    from tests.support.scenarios import scenario_dict

    data = scenario_dict("case1")
    data["vehicles"][2]["companion_address"] = "companion-3:40001"
    dns, clock = Dns({}), Clock()
    config = plant_config(validate(Scenario, data, "s.yaml"))
    runner = PlantRunner(config, tmp_path, True, monotonic=clock, resolve=dns)
    policy = runner.companion_addresses[2]
    assert runner.peers[2] is None and not policy.admits(("172.18.0.4", 40001), 0.0)
    assert runner._summary()["companion_address_resolve_failures"] == 1
    dns.table["companion-3"] = "172.18.0.4"
    clock.now_s += 0.5
    runner._follow_companion_addresses()
    assert runner.peers[2] is None  # not looked up again within the second
    clock.now_s += 0.5
    runner._follow_companion_addresses()
    assert runner.peers[2] == ("172.18.0.4", 40001)
    assert runner.core.link_open[2]  # its telemetry streams there before it speaks
    assert policy.admits(("172.18.0.4", 40001), 0.0) and policy.admits_host("172.18.0.4")
    dns.table["companion-3"] = "172.18.0.7"  # its container came back elsewhere
    clock.now_s += 1.0
    runner._follow_companion_addresses()
    assert runner.peers[2] == ("172.18.0.7", 40001)
    assert not policy.admits(("172.18.0.4", 40001), 0.0)
    assert policy.admits(("172.18.0.7", 40001), 0.0)
    del dns.table["companion-3"]  # down: the last address is kept
    clock.now_s += 1.0
    runner._follow_companion_addresses()
    assert runner.peers[2] == ("172.18.0.7", 40001)
    summary = runner._summary()
    assert (
        summary["companion_address_changes"],
        summary["companion_address_resolve_failures"],
    ) == (1, 2)
    assert runner.peers[1] is None  # a learnt address: nothing until it speaks


def test_a_tcp_client_from_another_host_than_the_configured_one_is_refused() -> None:
    """Its port is ephemeral, so the host is checked: from 127.0.0.1, a vehicle whose
    companion is configured elsewhere closes the connection at once and counts it; one
    configured at 127.0.0.1 takes it, as does one with no configured address."""
    import select
    import socket

    from sitl_plant.config import VehicleConfig
    from sitl_plant.tcp_link import TcpLinks
    from tests.support.ports import free_port_block

    base = free_port_block(3)
    vehicles = [
        VehicleConfig.model_validate(
            {
                "sysid": 1 + i,
                "initial": {"pos_ned_m": [0, 0, 0]},
                "link": {"host": "127.0.0.1", "port": 1},
                "camera_to": {"host": "127.0.0.1", "port": 2},
                "tcp": {"host": "127.0.0.1", "port": base + i},
            }
        )
        for i in range(3)
    ]
    policies = [
        CompanionAddress(signed=False, silence_s=1.0, configured=("192.0.2.1", 40001)),
        CompanionAddress(signed=False, silence_s=1.0, configured=COMPANION),
        CompanionAddress(signed=False, silence_s=1.0),
    ]
    links = TcpLinks(vehicles, lambda i, host: policies[i].admits_host(host))
    poller = select.poll()
    links.attach(poller)
    clients = [socket.create_connection(("127.0.0.1", base + i), timeout=5) for i in range(3)]
    try:
        for _ in range(5):
            for fd, _ in poller.poll(50):
                links.on_ready(fd, lambda _i, _d: 0)
        stats = links.stats()
        assert stats["1"]["clients_refused_other_host"] == 1
        assert (stats["1"]["clients_accepted"], stats["1"]["clients_connected"]) == (0, 0)
        assert clients[0].recv(1) == b""  # closed by the plant
        for sysid in ("2", "3"):
            assert "clients_refused_other_host" not in stats[sysid]
            assert stats[sysid]["clients_connected"] == 1
    finally:
        for client in clients:
            client.close()
        links.close()
