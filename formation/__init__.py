"""Orchestration of formation-sitl: scenarios, the ``formation`` command,
runs of the plant with one companion process per UAV, metrics and plots.

It may import ``sitl_plant`` and ``companion``; neither imports it.
"""
