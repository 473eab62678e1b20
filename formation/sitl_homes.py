"""Where each real SITL instance starts for a scenario: ``formation sitl-homes SCENARIO``.

Separate ArduPilot (or PX4) SITL instances each start at their own home, and
each has its own local origin there. To fly a scenario against them, start
instance ``N`` (UAV ``vehicles[N]``) where that UAV starts in the scenario's
formation frame: its initial north/east around the scenario's ``home``, on the
ground at the home's altitude (a real aircraft takes off from there), heading
along its initial course. The companions and ``formation camera`` then work in
the formation frame through GLOBAL_POSITION_INT (``own_state_source: global``).

One line per UAV: ``SYSID LAT,LON,ALT,HEADING`` -- the form of ArduPilot SITL's
``--home`` and ``sim_vehicle.py --custom-location``.
"""

from __future__ import annotations

from formation.scenario import Scenario
from mavlink_dialect.geodesy import ned_to_geodetic


def sitl_homes(scenario: Scenario) -> list[tuple[int, str]]:
    """(sysid, ``LAT,LON,ALT,HEADING``) of each UAV's SITL start."""
    home = scenario.home
    out = []
    for v in scenario.vehicles:
        north, east, _ = v.initial.pos_ned_m
        lat, lon, alt = ned_to_geodetic((north, east, 0.0), home.lat_deg, home.lon_deg, home.alt_m)
        heading = v.initial.chi_deg % 360.0
        out.append((v.sysid, f"{lat:.7f},{lon:.7f},{alt:.1f},{heading:g}"))
    return out
