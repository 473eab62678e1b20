"""Flight code of one UAV's companion computer.

It knows its vehicle only through MAVLink telemetry and its neighbours only
through camera packets, so it runs unchanged next to a real autopilot. It
never imports ``sitl_plant``.
"""
