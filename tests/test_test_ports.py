"""The tests' own port blocks lie below the kernel's ephemeral range, where no socket
bound without a port can take one between the check and the bind."""

from __future__ import annotations

from tests.support.ports import ephemeral_low, free_port_block, free_udp_block


def test_port_blocks_lie_below_the_ephemeral_range() -> None:
    top = ephemeral_low()
    for count in (1, 3, 24):
        for base in (free_udp_block(count), free_port_block(count)):
            assert base >= 1024 and base + count <= top, (base, count, top)


def test_blocks_handed_out_never_overlap() -> None:
    blocks = [range(b, b + 12) for b in (free_udp_block(12) for _ in range(40))]
    taken: set[int] = set()
    for block in blocks:
        assert not taken.intersection(block)
        taken.update(block)
