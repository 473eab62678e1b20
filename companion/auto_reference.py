"""``reference_selection: auto`` for one companion: its selector, a track per neighbour it
may follow, and the record of its switches. Pure: measurements and times in.

``companion/reference_selection.py`` holds the rules, ``companion/neighbour_tracks.py``
the EKFs; this joins them the way ``companion.core`` uses them, so the core only asks
which detections it wants, hands each one here, and once a step asks whether the
reference changed.
"""

from __future__ import annotations

from collections.abc import Callable

from companion.config import CompanionConfig
from companion.estimator import CameraMeasurement, NeighbourEstimator, UpdateOutcome
from companion.neighbour_tracks import NeighbourTracks
from companion.reference_selection import FormationGeometry, ReferenceSelector, SlotSpec, Switch

Vec3 = tuple[float, float, float]

MAX_SWITCHES_LOGGED = 1000
"""``reference_switch_log`` keeps the first this many switches (all are counted)."""


class AutoReference:
    def __init__(
        self,
        config: CompanionConfig,
        new_estimator: Callable[[], NeighbourEstimator],
        tracking_timeout_s: float,
    ) -> None:
        self._config = config
        self._new_estimator = new_estimator
        self._timeout_s = tracking_timeout_s
        self._geometry = FormationGeometry.from_slots(
            SlotSpec(s.sysid, s.reference_sysid, s.offset_ned_m) for s in config.formation
        )
        self.switches = 0
        self.switch_log: list[Switch] = []
        """Across autopilot restarts, as the companion's counters."""
        self.tracks_dropped = self.tracks_refused = self.tracks_restarted = 0
        self.selector, self.tracks = self._fresh()

    def _fresh(self) -> tuple[ReferenceSelector, NeighbourTracks]:
        coast_s = self._config.estimator.coast_time_s
        selector = ReferenceSelector(
            self._config.sysid,
            self._geometry,
            self._timeout_s,
            coast_s,
            self._config.auto_reference.hold_time_s,
        )
        tracks = NeighbourTracks(
            self._new_estimator,
            self._config.auto_reference.max_tracks,
            self._timeout_s,
            self._timeout_s + coast_s,
        )
        return selector, tracks

    def restart(self) -> None:
        """A new flight (the autopilot restarted): the designated reference and no tracks."""
        self._keep_track_counts()
        self.selector, self.tracks = self._fresh()

    def _keep_track_counts(self) -> None:
        self.tracks_dropped += self.tracks.dropped
        self.tracks_refused += self.tracks.refused
        self.tracks_restarted += self.tracks.restarted

    @property
    def current(self) -> int:
        """The reference in use."""
        return self.selector.current

    @property
    def offset_m(self) -> Vec3:
        """The offset to the reference in use, in the formation's offset frame."""
        return self.selector.offset_m

    def wanted(self, sysid: int) -> bool:
        """Is a detection of ``sysid`` of use: a neighbour it may follow."""
        return self.selector.is_candidate(sysid)

    def measure(
        self,
        sysid: int,
        measurement: CameraMeasurement,
        own_pos_ned_m: Vec3,
        own_chi_rad: float,
        own_gamma_rad: float,
        pose_variance: Vec3 = (0.0, 0.0, 0.0),
    ) -> UpdateOutcome | None:
        """Update ``sysid``'s track; None when it has no room (``max_tracks``)."""
        protect = (self.selector.current, self.selector.designated)
        return self.tracks.update(
            sysid, measurement, own_pos_ned_m, own_chi_rad, own_gamma_rad, protect, pose_variance
        )

    def estimator(self) -> NeighbourEstimator | None:
        """The track of the reference in use (None before it is ever measured)."""
        return self.tracks.estimator(self.selector.current)

    def last_seen_s(self) -> float | None:
        track = self.tracks.tracks.get(self.selector.current)
        return None if track is None else track.last_seen_s

    def select(self, time_s: float) -> Switch | None:
        """Apply the rules at ``time_s``; the switch made, if any, recorded."""
        switch = self.selector.update(time_s, self.tracks.sightings())
        if switch is not None:
            self.switches += 1
            if len(self.switch_log) < MAX_SWITCHES_LOGGED:
                self.switch_log.append(switch)
        return switch

    def counters(self) -> dict[str, object]:
        """What ``companion-<sysid>.json`` reports of the selection and the tracks."""
        return {
            "reference_in_use": self.selector.current,
            "reference_switches": self.switches,
            "reference_switch_log": [
                {
                    "t_s": round(s.time_s, 3),
                    "from": s.from_sysid,
                    "to": s.to_sysid,
                    "reason": s.reason.value,
                }
                for s in self.switch_log
            ],
            "neighbour_tracks": sorted(self.tracks.tracks),
            "tracks_dropped": self.tracks_dropped + self.tracks.dropped,
            "tracks_refused": self.tracks_refused + self.tracks.refused,
            "tracks_restarted": self.tracks_restarted + self.tracks.restarted,
        }
