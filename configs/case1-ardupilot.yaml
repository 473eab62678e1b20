# The paper's case 1 flown by emulated ArduPlanes in GUIDED mode: each companion
# turns its controller's accelerations into a bank angle (SET_ATTITUDE_TARGET,
# type_mask 198: roll only), a speed target (MAV_CMD_GUIDED_CHANGE_SPEED) and a
# height target (MAV_CMD_GUIDED_CHANGE_ALTITUDE), as a companion does with a real
# ArduPlane (docs/autopilots.md). The emulated autopilot banks with a first-order
# lag (0.5 s, as measured on ArduPlane SITL) and its TECS tracks speed and height.
base: case1.yaml
name: case1-ardupilot
description: "Paper case 1, every UAV an emulated ArduPlane (GUIDED: roll, speed and height targets)"

vehicle_defaults:
  autopilot: ardupilot
  ardupilot:
    # At the paper's scale (1.5 m/s, 2 m spacing, a path that descends at 1 m/s) the
    # TECS of a real plane (seconds) is far too slow: the height loop is made faster
    # (0.5 s, pitch 0.2 s) than the default plane's. The roll lag stays ArduPlane
    # SITL's measured 0.5 s, the speed loop 1 s.
    height_time_constant_s: 0.5
    pitch_time_constant_s: 0.2

companion:
  ardupilot:
    # The height target leads the slot by its climb rate times the TECS height time
    # constant plus half the command period (a target held for up to 0.1 s lags half
    # of that on average).
    altitude_lead_s: 0.55
    speed_horizon_s: 1.0

metrics: {settle_threshold_m: 1.0}
