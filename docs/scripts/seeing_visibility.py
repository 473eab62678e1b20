"""The table of docs/seeing.md, "Why case 3 needs a wide forward camera".

Flies a scenario in memory (all-around camera, as written) and, along the
trajectories it flies, prints for each follower and each forward field of view the
share of the flight its designated reference is inside the view (range 0.3-30 m), the
share with at least one neighbour it may follow (smaller (depth, sysid) rank) inside
it, and the longest time with none::

    .venv/bin/python docs/scripts/seeing_visibility.py configs/case3.yaml 60/40 90/60 110/60 120/70
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from companion.reference_selection import FormationGeometry, SlotSpec
from formation.inmemory import InMemoryFormation
from formation.scenario import load_scenario
from sitl_plant.camera import true_bearings

RANGE_M = (0.3, 30.0)


def main(scenario_path: str, fovs: list[str]) -> None:
    scenario = load_scenario(Path(scenario_path))
    formation = InMemoryFormation.from_scenario(scenario)
    formation.run()
    sysids = [v.sysid for v in scenario.vehicles]
    geometry = FormationGeometry.from_slots(
        SlotSpec(v.sysid, v.reference_sysid, v.offset_ned_m) for v in scenario.vehicles
    )
    steps: dict[float, dict[int, tuple[float, ...]]] = {}
    for row in formation.plant.truth_rows:
        steps.setdefault(row[0], {})[row[1]] = tuple(row[2:8])
    frames = [
        true_bearings(np.array([by[s] for s in sysids]))
        for _, by in sorted(steps.items())
        if len(by) == len(sysids)
    ]
    print("az/el   " + "  ".join(f"UAV {s}: ref % / any % / gap s" for s in sysids[1:]))
    for fov in fovs:
        az, el = (math.radians(float(x)) for x in fov.split("/"))
        cells = []
        for i, sysid in enumerate(sysids):
            reference = geometry.designated[sysid]
            if reference is None:
                continue
            j = sysids.index(reference)
            candidates = [sysids.index(c) for c in geometry.candidates(sysid)]
            ref_seen, any_seen = [], []
            for rng, azimuth, elevation in frames:
                view = (
                    (np.abs(azimuth[i]) <= az)
                    & (np.abs(elevation[i]) <= el)
                    & (rng[i] >= RANGE_M[0])
                    & (rng[i] <= RANGE_M[1])
                )
                ref_seen.append(bool(view[j]))
                any_seen.append(bool(view[candidates].any()))
            gap = longest = 0
            for seen in any_seen:
                gap = 0 if seen else gap + 1
                longest = max(longest, gap)
            cells.append(
                f"{sysid}: {100 * np.mean(ref_seen):.0f} / {100 * np.mean(any_seen):.0f} % / "
                f"{longest * scenario.dt_s:.1f} s"
            )
        print(f"{fov:7} " + "  ".join(cells))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
