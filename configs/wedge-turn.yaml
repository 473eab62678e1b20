# A six-UAV wedge through 90-degree turns (issue 13): level flight on a sine path
# y = 8.33 sin(0.12 x) at 1.5 m/s north, whose course swings between +45 and -45 deg:
# a 90-degree turn every 17 s, three in the minute. The turns are gentle (radius 8.3 m
# at their middle) because the wedge turns rigidly: a slot 4 m inside the turn flies
# at 1 - 4 / 8.3 of the leader's speed, and a fixed wing cannot fly slower than
# v_min (0.5 m/s) -- a sharper turn would ask the inner UAVs to stop.
# The offsets are in each reference's velocity frame (x ahead, y right, z down):
# the wedge stays a wedge through every turn. Forward cameras (+-60 deg azimuth,
# +-40 deg elevation, 0.3-30 m) with occlusion: UAV 4 sees the leader behind UAV 2.
# Automatic reference selection is on; with these slots every reference stays in its
# follower's view through the turns, so no switch is needed (tests/test_seeing_flights.py
# moves UAV 5's slot to the edge of its view to make it switch).
#
#              1              leader
#          2   6   3          2, 3: ref 1, (-3, -2) / (-3, +2); 6: ref 1, (-4, 0)
#      4               5      4: ref 2, (-3, -2); 5: ref 3, (-3, +2)
name: wedge-turn
description: "6-UAV wedge, offsets in the reference's velocity frame, 90-degree turns, forward cameras, occlusion, automatic reference selection"
seed: 0
dt_s: 0.01
duration_s: 60.0

path:
  x_of_t: {poly: [0.0, 1.5]}
  y_of_x:
    sin: [{amplitude: 8.333333333333334, wavenumber: 0.12}]
  z_of_x: {poly: [0.0]}

vehicle_defaults:
  limits:
    a_max_m_s2: [5.0, 5.0, 5.0]
    v_min_m_s: 0.5
    cruise_speed_m_s: 1.5
  setpoint_timeout_s: 1.0
  reference_selection: auto

vehicles:
  - {sysid: 1, role: leader, initial: {pos_ned_m: [0.3, -0.3, 0], v_m_s: 2.1, chi_deg: 45}}
  - sysid: 2
    reference_sysid: 1
    offset_ned_m: [-3, -2, 0]
    offset_frame: reference_velocity
    initial: {pos_ned_m: [-0.21, -3.14, 0], v_m_s: 2.1, chi_deg: 45}
  - sysid: 3
    reference_sysid: 1
    offset_ned_m: [-3, 2, 0]
    offset_frame: reference_velocity
    initial: {pos_ned_m: [-4.14, -0.41, 0], v_m_s: 2.1, chi_deg: 45}
  - sysid: 4
    reference_sysid: 2
    offset_ned_m: [-3, -2, 0]
    offset_frame: reference_velocity
    initial: {pos_ned_m: [-1.01, -7.67, 0], v_m_s: 2.1, chi_deg: 45}
  - sysid: 5
    reference_sysid: 3
    offset_ned_m: [-3, 2, 0]
    offset_frame: reference_velocity
    initial: {pos_ned_m: [-7.57, -1.81, 0], v_m_s: 2.1, chi_deg: 45}
  - sysid: 6
    reference_sysid: 1
    offset_ned_m: [-4, 0, 0]
    offset_frame: reference_velocity
    initial: {pos_ned_m: [-2.23, -2.33, 0], v_m_s: 2.1, chi_deg: 45}

controller:
  outer: {a: [1.5, 1.5, 1.5], rho: [1.0, 1.0, 1.0]}
  inner: {boundary_layer: 0.2}
  differentiator: {form: critical, R: 15.0, initial: first_input}

estimator:
  process_model: constant_acceleration
  jerk_sigma_m_s3: 4.0

camera:
  rate_hz: 100.0
  latency_s: 0.004
  range_sigma_m: 0.05
  angle_sigma_rad: 0.005
  fov_azimuth_half_deg: 60.0
  fov_elevation_half_deg: 40.0
  range_min_m: 0.3
  range_max_m: 30.0
  occlusion: {enabled: true, body_radius_m: 0.5}

auto_reference: {hold_time_s: 1.0, max_tracks: 8}

metrics: {settle_threshold_m: 1.0}
