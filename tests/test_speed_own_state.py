"""The own-state tracker's pose lookup, searched from the newest state, gives bit for bit
the pose a search from the oldest gives -- also at a time that falls exactly on a state,
where two intervals meet and the one that ends there must be taken."""

from __future__ import annotations

import itertools

from hypothesis import given, settings
from hypothesis import strategies as st

from companion.own_state import OwnStateTracker, Pose, _interpolate
from mavlink_dialect.telemetry import attitude_message, local_position_ned_message

angles = st.floats(-3.2, 3.2)


def reference_pose(tracker: OwnStateTracker, time_s: float) -> Pose | None:
    """The lookup as first written: the first interval, from the oldest, holding time_s."""
    history = tracker._history
    if not history or time_s >= history[-1][0] or time_s <= history[0][0]:
        return tracker.pose_at(time_s)
    for older, newer in itertools.pairwise(history):
        if older[0] <= time_s <= newer[0]:
            return _interpolate(older, newer, time_s)
    raise AssertionError("history is ordered")


@settings(max_examples=300, deadline=None)
@given(
    stamps_ms=st.lists(st.integers(0, 400), min_size=1, max_size=40),
    states=st.lists(
        st.tuples(st.floats(-50, 50), st.floats(0.0, 30.0), angles, angles, angles, angles),
        min_size=40,
        max_size=40,
    ),
    queries=st.lists(
        st.one_of(st.integers(0, 400).map(lambda ms: ms / 1000.0), st.floats(0.0, 0.4))
    ),
)
def test_pose_lookup_matches_a_search_from_the_oldest(
    stamps_ms: list[int],
    states: list[tuple[float, float, float, float, float, float]],
    queries: list[float],
) -> None:
    tracker = OwnStateTracker(history=8)
    for ms, (x, speed, chi, gamma, yaw, pitch) in zip(stamps_ms, states, strict=False):
        tracker.on_local_position(local_position_ned_message(ms, (x, -x, 3.0), speed, chi, gamma))
        tracker.on_attitude(attitude_message(ms, yaw, pitch, 0.1, -0.2))
    queries += [t for t, _ in tracker._history]  # exactly on a state
    for time_s in queries:
        assert repr(tracker.pose_at(time_s)) == repr(reference_pose(tracker, time_s))
