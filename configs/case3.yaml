# The paper's case 3 (Chen et al. 2023, Section 4.3, Table 3): eight UAVs on
# case 2's path. Chains: 1 <- 2 <- 5 <- 7, 1 <- 3 <- 4, 3 <- 6 <- 8.
name: case3
description: "Paper case 3: 8 UAVs, path [t, 5 sin(0.5x), 5 cos(0.5x) + 0.5x]"
seed: 0
dt_s: 0.01
duration_s: 30.0

path:                       # x_d = f(t), y_d = g(x_d), z_d = h(x_d), NED metres
  x_of_t: {poly: [0.0, 1.0]}
  y_of_x:
    sin: [{amplitude: 5.0, wavenumber: 0.5}]
  z_of_x:
    poly: [0.0, 0.5]
    cos: [{amplitude: 5.0, wavenumber: 0.5}]

vehicle_defaults:
  limits:
    a_max_m_s2: [5.0, 5.0, 5.0]
    v_min_m_s: 0.5
    cruise_speed_m_s: 1.5
  setpoint_timeout_s: 1.0

vehicles:
  - {sysid: 1, role: leader, initial: {pos_ned_m: [2, -2, 0], v_m_s: 0, chi_deg: 60}}
  - sysid: 2
    reference_sysid: 1
    offset_ned_m: [-2, 2, 0]
    initial: {pos_ned_m: [-2, 3, 0], v_m_s: 0, chi_deg: 60}
  - sysid: 3
    reference_sysid: 1
    offset_ned_m: [-2, -2, 0]
    initial: {pos_ned_m: [2, -1, 0], v_m_s: 0, chi_deg: 60}
  - sysid: 4
    reference_sysid: 3
    offset_ned_m: [-2, 2, 0]
    initial: {pos_ned_m: [-2, -1, 0], v_m_s: 0, chi_deg: 60}
  - sysid: 5
    reference_sysid: 2
    offset_ned_m: [-2, 2, 0]
    initial: {pos_ned_m: [-2, 2, 0], v_m_s: 0, chi_deg: 60}
  - sysid: 6
    reference_sysid: 3
    offset_ned_m: [-2, -2, 0]
    initial: {pos_ned_m: [2, -3, 0], v_m_s: 0, chi_deg: 60}
  - sysid: 7
    reference_sysid: 5
    offset_ned_m: [-2, -2, 0]
    initial: {pos_ned_m: [-2, 1, 0], v_m_s: 0, chi_deg: 60}
  - sysid: 8
    reference_sysid: 6
    offset_ned_m: [-2, 2, 0]
    initial: {pos_ned_m: [-2, -2, 0], v_m_s: 0, chi_deg: 60}

controller:
  outer: {a: [1.5, 1.5, 1.5], rho: [1.0, 1.0, 1.0]}
  inner:
    k: [2.0, 2.0, 2.0]
    tau: [0.05, 0.05, 0.05]
    b: [0.5, 0.5, 0.5]
    rho: [5.0, 5.0, 5.0]
    boundary_layer: null
  # Eq. (11) in the paper's form. The paper starts it at x1 = x2 = 0; started
  # so, its first outputs are spikes of about R * n(0) (chi_d is about 1 rad)
  # that saturate every input and, along case 3's four-deep chains, keep the
  # last followers from settling for 12 s or more. It starts at its first input
  # instead (x1 = n(0), x2 = 0); `initial: zero` is the paper's.
  differentiator: {form: paper, R: 20.0, initial: first_input}

estimator:
  process_model: constant_velocity
  accel_sigma_m_s2: 2.0
  # Tracks start from one detection at zero velocity, the paper's filter: its UAVs start
  # at rest, where that is the truth, and a velocity fitted through the first few
  # detections (the default, for UAVs that start in the air) only adds its noise along
  # these chains (case 3: settling up to 0.4 s later, up to a quarter more saturation).
  start_detections: 1

camera:
  rate_hz: 100.0
  latency_s: 0.004
  range_sigma_m: 0.05
  angle_sigma_rad: 0.005
  fov_azimuth_half_deg: 180.0      # all around
  fov_elevation_half_deg: 90.0
  range_min_m: 0.3
  range_max_m: 100.0
  dropout_probability: 0.0

start: {armed: true, mode: offboard}

metrics: {settle_threshold_m: 1.0}
