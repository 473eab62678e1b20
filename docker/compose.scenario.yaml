# The scenario compose.yaml flies (generated from configs/case1-compose.yaml).
name: case1-compose
description: Paper case 1, one container per process (docker compose)
seed: 0
dt_s: 0.01
duration_s: 30.0
path:
  x_of_t:
    poly:
    - 0.0
    - 1.0
  y_of_x:
    poly:
    - 0.5
    - 0.5
    sin:
    - amplitude: 1.0
      wavenumber: 0.5
  z_of_x:
    poly:
    - 0.0
    - 1.0
vehicle_defaults:
  limits:
    a_max_m_s2:
    - 5.0
    - 5.0
    - 5.0
    v_min_m_s: 0.5
    cruise_speed_m_s: 1.5
  setpoint_timeout_s: 1.0
vehicles:
- sysid: 1
  role: leader
  initial:
    pos_ned_m:
    - 2
    - -2
    - 0
    v_m_s: 0
    chi_deg: 60
- sysid: 2
  reference_sysid: 1
  offset_ned_m:
  - -2
  - 2
  - 0
  initial:
    pos_ned_m:
    - -2
    - 3
    - 0
    v_m_s: 0
    chi_deg: 60
- sysid: 3
  reference_sysid: 1
  offset_ned_m:
  - -2
  - -2
  - 0
  initial:
    pos_ned_m:
    - 2
    - -1
    - 0
    v_m_s: 0
    chi_deg: 60
- sysid: 4
  reference_sysid: 3
  offset_ned_m:
  - -2
  - 2
  - 0
  initial:
    pos_ned_m:
    - -2
    - -1
    - 0
    v_m_s: 0
    chi_deg: 60
controller:
  outer:
    a:
    - 1.5
    - 1.5
    - 1.5
    rho:
    - 1.0
    - 1.0
    - 1.0
  inner:
    k:
    - 2.0
    - 2.0
    - 2.0
    tau:
    - 0.05
    - 0.05
    - 0.05
    b:
    - 0.5
    - 0.5
    - 0.5
    rho:
    - 5.0
    - 5.0
    - 5.0
    boundary_layer: null
  differentiator:
    form: critical
    R: 20.0
    initial: first_input
estimator:
  process_model: constant_velocity
  accel_sigma_m_s2: 2.0
camera:
  rate_hz: 100.0
  latency_s: 0.004
  range_sigma_m: 0.05
  angle_sigma_rad: 0.005
  fov_azimuth_half_deg: 180.0
  fov_elevation_half_deg: 90.0
  range_min_m: 0.3
  range_max_m: 100.0
  dropout_probability: 0.0
start:
  armed: true
  mode: offboard
metrics:
  settle_threshold_m: 0.5
network:
  host: 0.0.0.0
  companion_host: companion-{sysid}
