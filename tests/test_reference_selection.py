"""Issue 13: automatic reference selection, the pure rules (companion/reference_selection.py)
and the per-neighbour tracks (companion/neighbour_tracks.py)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.estimator import (
    CameraMeasurement,
    ConstantVelocityModel,
    NeighbourEstimator,
    UpdateOutcome,
)
from companion.neighbour_tracks import NeighbourTracks
from companion.reference_selection import (
    FormationGeometry,
    ReferenceSelector,
    Sighting,
    SlotSpec,
    SwitchReason,
)

TIMEOUT_S, COAST_S, HOLD_S = 0.1, 1.0, 1.0

# Case 3's tree: 1 <- 2 <- 5 <- 7, 1 <- 3 <- 4, 3 <- 6 <- 8.
CASE3 = FormationGeometry.from_slots(
    [
        SlotSpec(1, None, (0.0, 0.0, 0.0)),
        SlotSpec(2, 1, (-2.0, 2.0, 0.0)),
        SlotSpec(3, 1, (-2.0, -2.0, 0.0)),
        SlotSpec(4, 3, (-2.0, 2.0, 0.0)),
        SlotSpec(5, 2, (-2.0, 2.0, 0.0)),
        SlotSpec(6, 3, (-2.0, -2.0, 0.0)),
        SlotSpec(7, 5, (-2.0, -2.0, 0.0)),
        SlotSpec(8, 6, (-2.0, 2.0, 0.0)),
    ]
)


def selector(sysid: int, geometry: FormationGeometry = CASE3) -> ReferenceSelector:
    return ReferenceSelector(sysid, geometry, TIMEOUT_S, COAST_S, HOLD_S)


def seen(last_s: float, since_s: float = 0.0, range_m: float = 3.0) -> Sighting:
    return Sighting(last_s, since_s, range_m)


def test_slots_compose_offsets_along_the_chain_and_depth_counts_links() -> None:
    assert CASE3.slots_m[7] == (-6.0, 2.0, 0.0)  # 5 <- 2 <- 1: (-2,2)+(-2,2)+(-2,-2)
    assert CASE3.depth[1] == 0 and CASE3.depth[3] == 1 and CASE3.depth[8] == 3
    # The offset to a neighbour is the difference of the slots: same place in NED.
    assert CASE3.offset_to(4, 3) == (-2.0, 2.0, 0.0)  # the configured one
    assert CASE3.offset_to(4, 1) == (-4.0, 0.0, 0.0)
    assert CASE3.offset_to(4, 2) == (-2.0, -2.0, 0.0)


def test_candidates_are_the_smaller_ranks_never_an_own_follower() -> None:
    # 3's followers are 4, 6 (direct) and 8 (below 6): none may be chosen, nor 2's
    # siblings of larger sysid. 3 may follow 1 or 2 (rank (1, 2) < (1, 3)).
    assert CASE3.candidates(3) == {1, 2}
    assert CASE3.candidates(2) == {1}
    assert CASE3.candidates(6) == {1, 2, 3, 4, 5}
    for sysid in range(2, 9):
        followers = {s for s in CASE3.slots_m if sysid in chain_of(s)[1:]}
        assert not followers & CASE3.candidates(sysid), sysid


def chain_of(sysid: int) -> list[int]:
    chain = [sysid]
    while (up := CASE3.designated[chain[-1]]) is not None:
        chain.append(up)
    return chain


def test_formation_geometry_refuses_cycles_strangers_and_repeats() -> None:
    with pytest.raises(ValueError, match="cycle"):
        FormationGeometry.from_slots([SlotSpec(1, 2, (0, 0, 0)), SlotSpec(2, 1, (0, 0, 0))])
    with pytest.raises(ValueError, match="not in it"):
        FormationGeometry.from_slots([SlotSpec(1, None, (0, 0, 0)), SlotSpec(2, 9, (0, 0, 0))])
    with pytest.raises(ValueError, match="twice"):
        FormationGeometry.from_slots([SlotSpec(1, None, (0, 0, 0)), SlotSpec(1, None, (0, 0, 0))])


def test_keeps_its_reference_until_it_is_out_of_sight_longer_than_the_coast_time() -> None:
    s = selector(4)
    s.update(0.0, {3: seen(0.0), 1: seen(0.0)})
    # 3 last seen at 0: still hers up to timeout + coast = 1.1 s.
    assert s.update(1.1, {3: seen(0.0), 1: seen(1.1)}) is None and s.current == 3
    switch = s.update(1.11, {3: seen(0.0), 1: seen(1.11)})
    assert switch is not None and switch.reason is SwitchReason.LOST
    assert (switch.from_sysid, switch.to_sysid, s.current) == (3, 1, 1)
    assert s.offset_m == (-4.0, 0.0, 0.0)


def test_a_reference_never_seen_counts_from_the_start() -> None:
    s = selector(4)
    assert s.update(5.0, {1: seen(5.0)}) is None  # the first update starts the clock
    assert s.update(6.1, {1: seen(6.1)}) is None
    switch = s.update(6.11, {1: seen(6.11)})
    assert switch is not None and switch.to_sysid == 1


def test_prefers_the_smallest_depth_then_the_nearest() -> None:
    s = selector(8)  # candidates 1..7; designated 6
    s.update(0.0, {})
    sightings = {
        5: seen(2.0, range_m=1.0),  # depth 2, nearest
        3: seen(2.0, range_m=9.0),  # depth 1
        2: seen(2.0, range_m=4.0),  # depth 1, nearer than 3
        1: seen(1.5, range_m=1.0),  # depth 0, but not seen within the timeout
    }
    switch = s.update(2.0, sightings)
    assert switch is not None and switch.to_sysid == 2
    # Nothing seen recently: no switch, the reference in use is kept (it is LOST).
    s2 = selector(7)
    s2.update(0.0, {})
    assert s2.update(2.0, {8: seen(2.0)}) is None  # 8 is no candidate of 7 (rank)
    assert s2.current == 5


def test_designated_wins_when_seen_even_over_a_shallower_neighbour() -> None:
    s = selector(4)
    s.update(0.0, {})
    s.update(2.0, {2: seen(2.0)})
    assert s.current == 2
    # 2 lost too; the designated (3) and the leader (1) are both seen: 3 is chosen.
    switch = s.update(4.0, {2: seen(2.0), 3: seen(4.0, since_s=4.0), 1: seen(4.0)})
    assert switch is not None and switch.to_sysid == 3


def test_returns_to_the_designated_only_after_the_hold_time_in_sight() -> None:
    s = selector(4)
    s.update(0.0, {})
    s.update(1.2, {1: seen(1.2)})
    assert s.current == 1
    # 3 back in sight since 2.0: not yet at 2.9, switched back at 3.0.
    assert s.update(2.9, {1: seen(2.9), 3: seen(2.9, since_s=2.0)}) is None
    assert s.current == 1
    switch = s.update(3.0, {1: seen(3.0), 3: seen(3.0, since_s=2.0)})
    assert switch is not None and switch.reason is SwitchReason.DESIGNATED_BACK
    assert s.current == 3 and s.offset_m == (-2.0, 2.0, 0.0)


def test_an_edge_of_the_view_does_not_make_it_flap() -> None:
    """The designated reference is out of view at the start, then blinks: 1.2 s in view
    (longer than the hold time), 1.2 s out (longer than timeout + coast), as at the
    edge of a field of view in a slow turn; from 40 s it stays in view. The UAV leaves
    it, returns once, leaves it again -- and then waits on the leader, which it sees
    throughout, until the designated one is steadily in sight (the doubled hold)."""
    s = selector(4)
    switches = []
    last: float | None = None
    since = 0.0
    for k in range(0, 6000):
        t = k * 0.01
        in_view = t >= 40.0 or (t >= 1.5 and ((t - 1.5) % 2.4) < 1.2)
        if in_view:  # measured; a new run after a gap
            if last is None or t - last > TIMEOUT_S:
                since = t
            last = t
        sightings = {1: seen(t)} if last is None else {1: seen(t), 3: seen(last, since)}
        if (switch := s.update(t, sightings)) is not None:
            switches.append(switch)
    reasons = [(w.to_sysid, w.reason) for w in switches]
    assert reasons == [
        (1, SwitchReason.LOST),
        (3, SwitchReason.DESIGNATED_BACK),
        (1, SwitchReason.LOST),
        (3, SwitchReason.DESIGNATED_BACK),
    ]
    assert switches[1].time_s == pytest.approx(2.5)  # in view since 1.5, hold 1 s
    assert switches[3].time_s == pytest.approx(41.9)  # in view from 39.9 s on, hold 2 s
    assert s.current == 3


def test_two_formations_never_mix() -> None:
    """Two trees, each under its own leader: a UAV of one never follows the other's."""
    geometry = FormationGeometry.from_slots(
        [
            SlotSpec(1, None, (0.0, 0.0, 0.0)),
            SlotSpec(2, 1, (-2.0, 2.0, 0.0)),
            SlotSpec(10, None, (0.0, 0.0, 0.0)),
            SlotSpec(11, 10, (-2.0, 2.0, 0.0)),
            SlotSpec(12, 11, (-2.0, 2.0, 0.0)),
        ]
    )
    assert geometry.candidates(12) == {10, 11}
    assert geometry.candidates(2) == {1}
    s = selector(12, geometry)
    s.update(0.0, {})
    assert s.update(2.0, {1: seen(2.0), 2: seen(2.0)}) is None and s.current == 11


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_whatever_each_uav_sees_the_formation_never_follows_itself_in_a_cycle(
    data: st.DataObject,
) -> None:
    n = data.draw(st.integers(3, 9))
    specs = [SlotSpec(1, None, (0.0, 0.0, 0.0))]
    for sysid in range(2, n + 1):
        ref = data.draw(st.integers(1, sysid - 1))
        specs.append(SlotSpec(sysid, ref, (-2.0, 1.0, 0.0)))
    order = data.draw(st.permutations(list(range(1, n + 1))))
    # Relabel so that system ids do not follow the tree's order.
    label = {old: new for old, new in zip(range(1, n + 1), order, strict=True)}
    specs = [
        SlotSpec(
            label[s.sysid],
            None if s.reference_sysid is None else label[s.reference_sysid],
            s.offset_m,
        )
        for s in specs
    ]
    geometry = FormationGeometry.from_slots(specs)
    selectors = {s.sysid: selector(s.sysid, geometry) for s in specs if s.reference_sysid}
    for step in range(40):
        t = step * 0.2
        for sysid, sel in selectors.items():
            visible = data.draw(st.sets(st.sampled_from(sorted(geometry.slots_m))), label="seen")
            sightings = {v: seen(t, 0.0, 1.0 + v) for v in visible if v != sysid}
            sel.update(t, sightings)
            assert sel.current in geometry.candidates(sysid)
        follows = {sysid: sel.current for sysid, sel in selectors.items()}
        for start in follows:
            path, current = [start], follows.get(start)
            while current is not None:
                assert current not in path, f"cycle {[*path, current]}"
                path.append(current)
                current = follows.get(current)


# --- tracks ---------------------------------------------------------------------


def tracks(max_tracks: int = 3) -> NeighbourTracks:
    model = ConstantVelocityModel(accel_noise_std_m_s2=2.0)
    return NeighbourTracks(
        lambda: NeighbourEstimator(model), max_tracks, TIMEOUT_S, TIMEOUT_S + COAST_S
    )


def detection(t: float, range_m: float = 3.0) -> CameraMeasurement:
    return CameraMeasurement(t, range_m, 0.1, 0.0, 0.05, 0.005)


def measure(
    tr: NeighbourTracks, sysid: int, t: float, protect: tuple[int, ...] = (), range_m: float = 3.0
) -> UpdateOutcome | None:
    return tr.update(sysid, detection(t, range_m), (0.0, 0.0, 0.0), 0.0, 0.0, protect)


def test_a_track_per_neighbour_with_its_unbroken_run() -> None:
    tr = tracks()
    for k in range(10):
        measure(tr, 2, k * 0.01)
    measure(tr, 3, 0.05, range_m=7.0)
    measure(tr, 2, 0.5)  # a gap of 0.41 s > the tracking timeout: a new run
    sightings = tr.sightings()
    assert set(sightings) == {2, 3}
    assert sightings[2].last_seen_s == 0.5 and sightings[2].seen_since_s == 0.5
    assert sightings[3] == Sighting(0.05, 0.05, 7.0)
    assert tr.estimator(2) is not tr.estimator(3)


def test_at_most_max_tracks_only_one_out_of_sight_and_unprotected_is_given_up() -> None:
    tr = tracks(max_tracks=2)
    measure(tr, 2, 0.0)
    measure(tr, 3, 0.05)
    # Both in sight (measured within 0.1 s): the newcomer is refused, none dropped.
    assert measure(tr, 4, 0.1) is None
    assert set(tr.tracks) == {2, 3} and (tr.refused, tr.dropped) == (1, 0)
    # Both out of sight: the one seen longest ago goes.
    assert measure(tr, 4, 0.5) is not None
    assert set(tr.tracks) == {3, 4} and tr.dropped == 1
    # A protected track (the reference in use, the designated one) never goes.
    measure(tr, 5, 1.0, protect=(3,))
    assert set(tr.tracks) == {3, 5}
    assert measure(tr, 6, 2.0, protect=(3, 5)) is None and len(tr.tracks) == 2
    one = tracks(max_tracks=1)
    measure(one, 2, 0.0, protect=(2,))
    assert measure(one, 3, 5.0, protect=(2,)) is None and set(one.tracks) == {2}


def test_more_candidates_in_view_than_tracks_keeps_the_tracked_ones_warm() -> None:
    tr = tracks(max_tracks=2)
    for k in range(100):
        for sysid in (2, 3, 4):
            measure(tr, sysid, k * 0.01)
    assert set(tr.tracks) == {2, 3} and tr.dropped == 0 and tr.refused == 100
    for sysid in (2, 3):
        estimator = tr.estimator(sysid)
        assert estimator is not None and estimator.counters.accepted == 99


def test_a_stale_track_restarts_from_its_next_detection() -> None:
    tr = tracks()
    measure(tr, 2, 0.0)
    first = tr.estimator(2)
    measure(tr, 2, 1.05)  # within timeout + coast: the same filter
    assert tr.estimator(2) is first and tr.restarted == 0
    measure(tr, 2, 2.2)  # 1.15 s unseen: stale
    assert tr.estimator(2) is not first and tr.restarted == 1
    estimator = tr.estimator(2)
    assert estimator is not None and math.isclose(estimator.time_s or 0.0, 2.2)
