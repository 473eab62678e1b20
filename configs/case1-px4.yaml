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

metrics: {settle_threshold_m: 1.0}
