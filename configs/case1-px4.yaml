# The paper's case 1 flown by emulated PX4 fixed-wings in OFFBOARD: each companion
# sends its predicted own path -- position, velocity and acceleration in
# MAV_FRAME_LOCAL_NED, type_mask 3072 -- as PX4 fixed-wing offboard needs
# (docs/autopilots.md). PX4 follows the path laterally with the acceleration as
# curvature, and flies its trim airspeed: offboard cannot command a speed.
base: case1.yaml
name: case1-px4
description: "Paper case 1, every UAV an emulated PX4 fixed-wing (OFFBOARD: position, velocity, acceleration)"

vehicle_defaults:
  autopilot: px4

companion:
  px4:
    # The setpoint's z is the slot's height leading by its climb rate (PX4's TECS
    # flies the setpoint's altitude; the predicted own height would hold it).
    altitude_lead_s: 1.0
    # PX4 fixed-wing offboard flies its trim airspeed, whatever the setpoint says:
    # the only speed channel is the FW_AIRSPD_TRIM parameter, written at runtime
    # (PX4 re-reads it the next control cycle and saves parameters at most every 2 s).
    # Case 1 needs it at 10 Hz; docs/autopilots.md says what that costs.
    trim_airspeed_control: true
    param_period_s: 0.1
    speed_horizon_s: 0.7
    speed_deadband_m_s: 0.01

metrics: {settle_threshold_m: 1.0}
