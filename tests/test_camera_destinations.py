"""The plant's camera destinations: names looked up again, literals kept, failures
keep the last address."""

from __future__ import annotations

import pytest

from mavlink_dialect.config_base import Address
from sitl_plant.destinations import ResolvedAddresses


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
    to = ResolvedAddresses(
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
    to = ResolvedAddresses([Address(host="companion-3", port=5002)], dns, refresh_s=0.5)
    to.start(0.0)
    del dns.table["companion-3"]  # the container is down
    to.refresh(0.5)
    to.refresh(1.0)
    assert to[0] == ("172.18.0.4", 5002)
    assert (to.changes, to.failures) == (0, 2)


def test_a_name_that_does_not_resolve_at_start_is_an_error() -> None:
    to = ResolvedAddresses([Address(host="companion-9", port=5003)], Resolver({}))
    with pytest.raises(OSError, match="companion-9"):
        to.start(0.0)


def test_a_companion_address_that_does_not_resolve_at_start_is_found_later() -> None:
    """Not strict (a configured companion address, from the plant's start): a name not
    known yet is None and counted, and is found by a later look-up."""
    dns = Resolver({"127.0.0.1": "127.0.0.1"})
    addresses = [Address(host="127.0.0.1", port=5000), Address(host="companion-4", port=5004)]
    to = ResolvedAddresses(addresses, dns, refresh_s=1.0)
    assert to.start(0.0, strict=False) == [0]
    assert (to[0], to[1], to.failures) == (("127.0.0.1", 5000), None, 1)
    assert to.refresh(1.0) == []  # still unknown
    dns.table["companion-4"] = "172.18.0.5"  # its container runs
    assert to.refresh(1.5) == []  # not yet looked up again
    assert to.refresh(2.0) == [1]
    assert to[1] == ("172.18.0.5", 5004)
    assert (to.changes, to.failures) == (0, 2)  # found is no change
    dns.table["companion-4"] = "172.18.0.6"
    assert to.refresh(3.0) == [1]
    assert to.changes == 1


@pytest.mark.parametrize(
    ("host", "why"),
    [("::1", "IPv6"), ("a..b", "not a valid host name"), ("x" * 70, "not a valid host name")],
)
def test_an_address_the_resolver_could_not_take_is_refused_in_the_configuration(
    host: str, why: str
) -> None:
    """``socket.gethostbyname`` never resolves an IPv6 literal (and a plant that took one
    would wait for it for good), and raises UnicodeError, not OSError, on an empty
    label or one over 63 characters (a traceback at the plant's start)."""
    with pytest.raises(ValueError, match=why):
        Address(host=host, port=5003)
    assert Address(host="uav3-companion", port=5003).host == "uav3-companion"


def test_a_resolver_error_that_is_not_an_oserror_is_a_failed_look_up() -> None:
    def resolve(host: str) -> str:
        raise UnicodeError("label too long")

    lenient = ResolvedAddresses([Address(host="companion-9", port=5003)], resolve)
    assert lenient.start(0.0, strict=False) == []
    assert lenient.failures == 1
    strict = ResolvedAddresses([Address(host="companion-9", port=5003)], resolve)
    with pytest.raises(OSError, match="label too long"):
        strict.start(0.0)
