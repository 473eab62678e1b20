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
