# Four UAVs at a real small aircraft's scale, flown by emulated ArduPlanes in
# GUIDED mode, and meant to be flown unchanged against four real ArduPlane SITL
# instances (docs/autopilots.md has the recipe). About 18-25 m/s along a path that
# turns through +-50 degrees, 40 m spacing in a wedge (2 left of the leader, 3 right,
# 4 right of 3), a 300 m camera, bank <= 45 deg, airspeed within 12-28 m/s.
# The TECS is given real-aircraft time constants (3 s), the roll lag ArduPlane
# SITL's measured 0.5 s.
name: ardupilot-wedge
description: "4 emulated ArduPlanes, 20 m/s, 40 m wedge, S-turns, 300 m camera"
seed: 0
dt_s: 0.02
duration_s: 120.0

path:                       # x_d = f(t), y_d = g(x_d), z_d = h(x_d), NED metres
  x_of_t: {poly: [0.0, 16.0]}
  y_of_x:
    sin: [{amplitude: 300.0, wavenumber: 0.004}]
  z_of_x: {poly: [-100.0]}

vehicle_defaults:
  autopilot: ardupilot
  limits:
    a_max_m_s2: [2.0, 4.0, 9.8]     # a_z = g tan(45 deg)
    v_min_m_s: 12.0
    cruise_speed_m_s: 18.0
  setpoint_timeout_s: 1.0
  ardupilot:
    roll_time_constant_s: 0.5
    roll_limit_deg: 45.0
    speed_time_constant_s: 3.0
    height_time_constant_s: 3.0
    pitch_time_constant_s: 0.5
    climb_rate_max_m_s: 5.0
    sink_rate_max_m_s: 5.0
    airspeed_min_m_s: 12.0
    airspeed_max_m_s: 28.0

companion:
  # Separate ArduPlane SITL instances each have their own local origin: the
  # companions take their state from GLOBAL_POSITION_INT around `home` instead.
  own_state_source: global
  # A real SITL leader boots and takes off long before the formation: its path starts
  # when it is engaged (here that is t = 0, the same flight as from boot).
  path_time_origin: engaged
  ardupilot:
    roll_limit_deg: 45.0
    speed_horizon_s: 3.0            # the TECS speed time constant
    altitude_lead_s: 3.05           # its height time constant + half the command period
    airspeed_min_m_s: 12.0          # AIRSPEED_MIN..MAX: ArduPlane refuses a target outside
    airspeed_max_m_s: 28.0          # (FAILED), so a target beyond is clamped, not lost
    speed_deadband_m_s: 0.1
    altitude_deadband_m: 0.2

vehicles:
  - {sysid: 1, role: leader, initial: {pos_ned_m: [0, 10, -100], v_m_s: 18, chi_deg: 50}}
  - sysid: 2
    reference_sysid: 1
    offset_ned_m: [-40, -40, 0]
    initial: {pos_ned_m: [-50, -30, -110], v_m_s: 18, chi_deg: 50}
  - sysid: 3
    reference_sysid: 1
    offset_ned_m: [-40, 40, 0]
    initial: {pos_ned_m: [-30, 55, -95], v_m_s: 18, chi_deg: 50}
  - sysid: 4
    reference_sysid: 3
    offset_ned_m: [-40, 40, 0]
    initial: {pos_ned_m: [-85, 70, -100], v_m_s: 18, chi_deg: 50}

controller:
  outer: {a: [5.0, 5.0, 3.0], rho: [0.4, 0.4, 0.2]}
  inner:
    k: [0.5, 2.0, 1.0]
    tau: [0.05, 0.01, 0.01]
    b: [0.5, 0.1, 0.1]
    rho: [1.0, 5.0, 5.0]
    boundary_layer: 0.05
  differentiator: {form: paper, R: 10.0, initial: first_input}

estimator:
  process_model: constant_velocity
  accel_sigma_m_s2: 2.0
  initial_velocity_sigma_m_s: 10.0

camera:
  rate_hz: 50.0
  latency_s: 0.02
  range_sigma_m: 0.5
  angle_sigma_rad: 0.002
  range_min_m: 1.0
  range_max_m: 300.0

start: {armed: true, mode: offboard}

metrics: {settle_threshold_m: 5.0}
