"""One EKF per neighbour in sight (issue 13's ``auto``), so that a switch of reference
starts from a warm estimate. Pure: measurements and times in.

A track keeps when it was last measured and since when without a break (a gap
above the tracking timeout breaks the run); one not measured for longer than the
tracking timeout plus the coast time is stale and restarts from its next
detection, as a fixed follower's estimator does once its reference is lost. At
most ``max_tracks`` are kept: a new neighbour beyond that replaces the track
measured longest ago, never the one ``keep`` names (the reference in use).
"""

from __future__ import annotations

from collections.abc import Callable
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
        """Tracks given up for a new neighbour (``max_tracks``)."""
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
        keep: int,
    ) -> UpdateOutcome:
        """Measure ``sysid``'s track (made, or restarted if stale, first)."""
        time_s = measurement.image_time_s
        track = self.tracks.get(sysid)
        if track is None:
            if len(self.tracks) >= self._max:
                self._drop_oldest(keep)
            track = self.tracks[sysid] = Track(self._new())
        elif track.last_seen_s is not None and time_s - track.last_seen_s > self._stale_s:
            track.estimator = self._new()
            track.last_seen_s = track.seen_since_s = None
            self.restarted += 1
        outcome = track.estimator.update(measurement, own_pos_ned_m, own_chi_rad, own_gamma_rad)
        if outcome in (UpdateOutcome.ACCEPTED, UpdateOutcome.INITIALISED):
            last = track.last_seen_s
            if last is None or time_s - last > self._gap_s:
                track.seen_since_s = time_s
            track.last_seen_s = time_s
            track.range_m = measurement.range_m
        return outcome

    def _drop_oldest(self, keep: int) -> None:
        others = [(t.last_seen_s or -1e300, s) for s, t in self.tracks.items() if s != keep]
        if others:
            del self.tracks[min(others)[1]]
            self.dropped += 1

    def sightings(self) -> dict[int, Sighting]:
        """Every track measured at least once, for ``ReferenceSelector.update``."""
        return {
            sysid: Sighting(t.last_seen_s, t.seen_since_s, t.range_m)
            for sysid, t in self.tracks.items()
            if t.last_seen_s is not None and t.seen_since_s is not None
        }
