"""Automatic reference selection (issue 13; the paper's future work): pure, time passed in.

Every companion knows the formation's designed geometry from its configuration
(``CompanionConfig.formation``): each UAV's designated reference and offset. From
it, each UAV's **slot** relative to the leader (the offsets summed along its
chain) and its **rank** ``(depth, sysid)``: depth is the number of links to the
leader in the designed tree.

Rules (``reference_selection: auto``):

1. The UAV follows its designated reference while it sees it.
2. When the reference in use has not been measured for longer than the tracking
   timeout plus the coast time (the moment a fixed follower would be ``LOST``), the
   UAV switches to the best neighbour it does see (measured within the tracking
   timeout): the designated reference if it is seen, else the one of smallest
   depth, then the nearest (estimated range). The offset to it is recomposed from
   the two slots: ``slot(own) - slot(candidate)``, so the place it flies to is the
   same (exactly with NED offsets; with offsets in the reference's course frame,
   when every UAV flies the same course). If it sees none, a candidate measured
   within the coast time (its track still predicts it) is better than flying level
   away.
3. It switches back to the designated reference once that has been seen without a
   break (no gap above the tracking timeout) for the hold time -- hysteresis:
   leaving needs the coast time without it, returning needs the hold time with it.
   The hold time doubles with each return in the last ``FLAP_WINDOW_S`` (``hold_time_s``,
   then 2, 4, 8 and at most ``MAX_HOLD_FACTOR`` times it): a reference that keeps
   coming into view for a little longer than the hold time and leaving it for a little
   longer than the coast time (the edge of a field of view in a slow turn) would
   otherwise take it back and forth every few seconds; so it stays on the
   neighbour it sees steadily, and returns for good once the designated one is in
   sight steadily.
4. **Only neighbours of smaller rank are candidates.** A UAV's own followers --
   every UAV below it in the designed tree, not only its direct ones -- are deeper,
   so never candidates. And because every UAV only ever follows a UAV of smaller
   rank (the designated reference is one link nearer the leader, and a total order
   has no cycles), the formation can never end up following itself in a cycle,
   whatever each UAV happens to see. Without a radio link a UAV cannot know whom
   its neighbours follow at the moment, so this has to hold by construction. The
   price: of two UAVs at the same depth only the one with the larger system id may
   follow the other. Candidates are also in the UAV's own tree (a scenario may fly
   two formations, each under its own leader): a slot is only defined relative to
   its own leader.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import NamedTuple

Vec3 = tuple[float, float, float]

FLAP_WINDOW_S = 60.0
"""Returns to the designated reference within this long double the next hold time."""
MAX_HOLD_FACTOR = 16.0
"""The hold time grows to at most this many times ``hold_time_s``."""


class SlotSpec(NamedTuple):
    """One UAV of the designed formation."""

    sysid: int
    reference_sysid: int | None
    """None: the leader (the formation's root)."""
    offset_m: Vec3
    """Relative to its designated reference, in the formation's offset frame."""


@dataclass(frozen=True)
class FormationGeometry:
    """Slots and ranks of the designed formation (a tree rooted at its leader)."""

    slots_m: Mapping[int, Vec3]
    """Each UAV's slot relative to the leader, in the offset frame, m."""
    depth: Mapping[int, int]
    """Links from each UAV to the leader in the designed tree."""
    designated: Mapping[int, int | None]
    """Each UAV's designated reference."""
    root: Mapping[int, int]
    """The leader at the top of each UAV's tree."""

    @classmethod
    def from_slots(cls, specs: Iterable[SlotSpec]) -> FormationGeometry:
        """Slots composed from the offsets; ``ValueError`` on a cycle, a reference that is
        not in the formation, or a UAV listed twice."""
        by_sysid: dict[int, SlotSpec] = {}
        for spec in specs:
            if spec.sysid in by_sysid:
                raise ValueError(f"formation: UAV {spec.sysid} is listed twice")
            by_sysid[spec.sysid] = spec
        slots: dict[int, Vec3] = {}
        depth: dict[int, int] = {}
        root: dict[int, int] = {}
        for sysid in by_sysid:
            chain = [sysid]
            while (up := by_sysid[chain[-1]].reference_sysid) is not None:
                if up not in by_sysid:
                    raise ValueError(f"formation: UAV {chain[-1]} follows {up}, not in it")
                if up in chain:
                    raise ValueError(f"formation: cycle {' -> '.join(map(str, [*chain, up]))}")
                chain.append(up)
            x = y = z = 0.0
            for member in chain[:-1]:
                o = by_sysid[member].offset_m
                x, y, z = x + o[0], y + o[1], z + o[2]
            slots[sysid] = (x, y, z)
            depth[sysid] = len(chain) - 1
            root[sysid] = chain[-1]
        designated = {s: spec.reference_sysid for s, spec in by_sysid.items()}
        return cls(slots, depth, designated, root)

    def rank(self, sysid: int) -> tuple[int, int]:
        """``(depth, sysid)``: a UAV only ever follows one of smaller rank."""
        return self.depth[sysid], sysid

    def offset_to(self, sysid: int, reference_sysid: int) -> Vec3:
        """Where ``sysid``'s slot is relative to ``reference_sysid``'s, m."""
        own, ref = self.slots_m[sysid], self.slots_m[reference_sysid]
        return own[0] - ref[0], own[1] - ref[1], own[2] - ref[2]

    def candidates(self, sysid: int) -> frozenset[int]:
        """Every UAV ``sysid`` may follow: those of smaller rank in its own tree."""
        own, tree = self.rank(sysid), self.root[sysid]
        return frozenset(s for s in self.slots_m if self.rank(s) < own and self.root[s] == tree)


class Sighting(NamedTuple):
    """What the companion's track of one neighbour says at a time."""

    last_seen_s: float
    """Image time of its last accepted measurement."""
    seen_since_s: float
    """Start of the unbroken run of measurements that ends at ``last_seen_s``."""
    range_m: float
    """Its range at the last accepted measurement (as measured), m."""


class SwitchReason(enum.Enum):
    LOST = "lost"
    """The reference in use was out of sight longer than the coast time."""
    DESIGNATED_BACK = "designated_back"
    """The designated reference was seen again for the hold time."""


class Switch(NamedTuple):
    time_s: float
    from_sysid: int
    to_sysid: int
    reason: SwitchReason


class ReferenceSelector:
    """Which neighbour one follower keeps formation on, now."""

    def __init__(
        self,
        sysid: int,
        geometry: FormationGeometry,
        tracking_timeout_s: float,
        coast_time_s: float,
        hold_time_s: float,
    ) -> None:
        designated = geometry.designated[sysid]
        if designated is None:
            raise ValueError("the leader has no reference to select")
        self.sysid = sysid
        self.geometry = geometry
        self.designated = designated
        self.current = designated
        self._candidates = geometry.candidates(sysid)
        self._fresh_s = tracking_timeout_s
        self._lost_after_s = tracking_timeout_s + coast_time_s
        self._hold_s = hold_time_s
        self._started_s: float | None = None
        self._returns_s: deque[float] = deque()
        """Times of the returns to the designated reference within ``FLAP_WINDOW_S``."""

    @property
    def offset_m(self) -> Vec3:
        """The offset to the reference in use (the designated one's is the configured)."""
        return self.geometry.offset_to(self.sysid, self.current)

    def is_candidate(self, sysid: int) -> bool:
        return sysid in self._candidates

    def hold_s(self, time_s: float) -> float:
        """The hold time now: ``hold_time_s`` doubled for each return in the window."""
        while self._returns_s and time_s - self._returns_s[0] > FLAP_WINDOW_S:
            self._returns_s.popleft()
        return self._hold_s * min(MAX_HOLD_FACTOR, 2.0 ** len(self._returns_s))

    def update(self, time_s: float, sightings: Mapping[int, Sighting]) -> Switch | None:
        """Apply the rules at ``time_s``; the switch made, if any."""
        designated = sightings.get(self.designated)
        if (
            self.current != self.designated
            and designated is not None
            and time_s - designated.last_seen_s <= self._fresh_s
            and designated.last_seen_s - designated.seen_since_s >= self.hold_s(time_s)
        ):
            self._returns_s.append(time_s)
            return self._switch(time_s, self.designated, SwitchReason.DESIGNATED_BACK)
        if self._started_s is None:
            self._started_s = time_s
        current = sightings.get(self.current)
        # A reference never seen counts as last seen at the first update (the start).
        last_seen_s = self._started_s if current is None else current.last_seen_s
        if time_s - last_seen_s <= self._lost_after_s:
            return None
        best: tuple[int, int, int, float] | None = None
        chosen: int | None = None
        for sysid, sighting in sightings.items():
            if sysid == self.current or sysid not in self._candidates:
                continue
            age_s = time_s - sighting.last_seen_s
            if age_s > self._lost_after_s:
                continue
            key = (
                0 if age_s <= self._fresh_s else 1,
                0 if sysid == self.designated else 1,
                self.geometry.depth[sysid],
                sighting.range_m if math.isfinite(sighting.range_m) else math.inf,
            )
            if best is None or key < best:
                best, chosen = key, sysid
        if chosen is None:
            return None
        return self._switch(time_s, chosen, SwitchReason.LOST)

    def _switch(self, time_s: float, to_sysid: int, reason: SwitchReason) -> Switch:
        switch = Switch(time_s, self.current, to_sysid, reason)
        self.current = to_sysid
        return switch
