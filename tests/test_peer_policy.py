"""Issue 14: whom a vehicle's UDP link takes for its companion (sitl_plant/peer_policy.py)."""

from __future__ import annotations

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
