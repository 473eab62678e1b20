"""The plant's camera destinations: names looked up again, literals kept, failures
keep the last address."""

from __future__ import annotations

import pytest

from mavlink_dialect.config_base import Address
from sitl_plant.destinations import CameraDestinations


class Resolver:
    def __init__(self, table: dict[str, str]) -> None:
        self.table = table
        self.asked: list[str] = []

    def __call__(self, host: str) -> str:
        self.asked.append(host)
        if host not in self.table:
            raise OSError(f"{host}: name unknown")
        return self.table[host]


def test_a_name_that_moves_is_found_again_after_the_refresh_period() -> None:
    dns = Resolver({"companion-2": "172.18.0.3", "127.0.0.1": "127.0.0.1"})
    to = CameraDestinations(
        [Address(host="127.0.0.1", port=5000), Address(host="companion-2", port=5001)],
        dns,
        refresh_s=1.0,
    )
    to.start(10.0)
    assert (to[0], to[1]) == (("127.0.0.1", 5000), ("172.18.0.3", 5001))
    dns.table["companion-2"] = "172.18.0.9"  # the container came back elsewhere
    to.refresh(10.5)
    assert to[1] == ("172.18.0.3", 5001)  # not yet looked up again
    asked = len(dns.asked)
    to.refresh(11.0)
    assert to[1] == ("172.18.0.9", 5001)
    assert dns.asked[asked:] == ["companion-2"]  # a literal is never looked up again
    assert (to.changes, to.failures) == (1, 0)
    to.refresh(12.0)
    assert to.changes == 1  # the same address is no change


def test_a_name_that_no_longer_resolves_keeps_its_last_address() -> None:
    dns = Resolver({"companion-3": "172.18.0.4"})
    to = CameraDestinations([Address(host="companion-3", port=5002)], dns, refresh_s=0.5)
    to.start(0.0)
    del dns.table["companion-3"]  # the container is down
    to.refresh(0.5)
    to.refresh(1.0)
    assert to[0] == ("172.18.0.4", 5002)
    assert (to.changes, to.failures) == (0, 2)


def test_a_name_that_does_not_resolve_at_start_is_an_error() -> None:
    to = CameraDestinations([Address(host="companion-9", port=5003)], Resolver({}))
    with pytest.raises(OSError, match="companion-9"):
        to.start(0.0)
