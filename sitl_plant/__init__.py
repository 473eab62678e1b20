"""The simulated world and its autopilots: fixed-wing kinematics of every UAV,
their cameras, and one MAVLink vehicle endpoint per UAV.
"""
