"""One EKF per neighbour in sight (issue 13's ``auto``), so that a switch of reference
starts from a warm estimate. Pure: measurements and times in.

A track keeps when it was last measured and since when without a break (a gap
above the tracking timeout breaks the run); one not measured for longer than the
tracking timeout plus the coast time is stale and restarts from its next
detection, as a fixed follower's estimator does once its reference is lost.

At most ``max_tracks`` are kept. A new neighbour beyond that takes the place of
the track measured longest ago among those out of sight (not measured within the
tracking timeout) and not protected (the reference in use, the designated
reference); if every track is in sight or protected, the newcomer is refused and
counted. So tracks in sight are never given up for another: with more candidates
in view than ``max_tracks`` the ones tracked first stay warm, rather than each
new detection evicting another track before it ever converges.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection
from dataclasses import dataclass

from companion.estimator import CameraMeasurement, NeighbourEstimator, UpdateOutcome
from companion.reference_selection import Sighting

Vec3 = tuple[float, float, float]


@dataclass
class Track:
    estimator: NeighbourEstimator
    last_seen_s: float | None = None
    """Image time of the last accepted measurement."""
    seen_since_s: float | None = None
    """Start of the unbroken run of accepted measurements."""
    range_m: float = float("inf")
    """Range of the last accepted measurement, m."""


class NeighbourTracks:
    def __init__(
        self,
        new_estimator: Callable[[], NeighbourEstimator],
        max_tracks: int,
        tracking_timeout_s: float,
        stale_after_s: float,
    ) -> None:
        self._new = new_estimator
        self._max = max_tracks
        self._gap_s = tracking_timeout_s
        self._stale_s = stale_after_s
        self.tracks: dict[int, Track] = {}
        self.dropped = 0
        """Tracks out of sight given up for a new neighbour (``max_tracks``)."""
        self.refused = 0
        """Detections of a new neighbour refused: every track in sight or protected."""
        self.restarted = 0
        """Stale tracks restarted from a new detection."""

    def estimator(self, sysid: int) -> NeighbourEstimator | None:
        track = self.tracks.get(sysid)
        return None if track is None else track.estimator

    def update(
        self,
        sysid: int,
        measurement: CameraMeasurement,
        own_pos_ned_m: Vec3,
        own_chi_rad: float,
        own_gamma_rad: float,
        protect: Collection[int],
        pose_variance: Vec3 = (0.0, 0.0, 0.0),
    ) -> UpdateOutcome | None:
        """Measure ``sysid``'s track (made, or restarted if stale, first); None when a new
        track has no room (``max_tracks``, ``protect``: tracks never given up)."""
        time_s = measurement.image_time_s
        track = self.tracks.get(sysid)
        if track is None:
            if len(self.tracks) >= self._max and not self._drop_oldest(time_s, protect):
                self.refused += 1
                return None
            track = self.tracks[sysid] = Track(self._new())
        elif track.last_seen_s is not None and time_s - track.last_seen_s > self._stale_s:
            track.estimator = self._new()
            track.last_seen_s = track.seen_since_s = None
            self.restarted += 1
        outcome = track.estimator.update(
            measurement, own_pos_ned_m, own_chi_rad, own_gamma_rad, pose_variance
        )
        if outcome in (UpdateOutcome.ACCEPTED, UpdateOutcome.INITIALISED):
            last = track.last_seen_s
            if last is None or time_s - last > self._gap_s:
                track.seen_since_s = time_s
            if last is None or time_s >= last:  # a late one, used by a re-run, is not news
                track.last_seen_s = time_s
                track.range_m = measurement.range_m
        return outcome

    def _drop_oldest(self, time_s: float, protect: Collection[int]) -> bool:
        """Give up the track seen longest ago among those out of sight and not protected;
        False if there is none."""
        out_of_sight = [
            (-math.inf if t.last_seen_s is None else t.last_seen_s, s)
            for s, t in self.tracks.items()
            if s not in protect and (t.last_seen_s is None or time_s - t.last_seen_s > self._gap_s)
        ]
        if not out_of_sight:
            return False
        del self.tracks[min(out_of_sight)[1]]
        self.dropped += 1
        return True

    def sightings(self) -> dict[int, Sighting]:
        """Every track measured at least once, for ``ReferenceSelector.update``."""
        return {
            sysid: Sighting(t.last_seen_s, t.seen_since_s, t.range_m)
            for sysid, t in self.tracks.items()
            if t.last_seen_s is not None and t.seen_since_s is not None
        }
