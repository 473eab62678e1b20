# The paper's case 3 with issue 12's estimator and smoother controller: the
# constant-acceleration EKF (9 states) estimates the reference's velocity without
# the constant-velocity model's lag; the sliding terms' sign() has a boundary layer;
# the Eq. (11) differentiators are critically damped; the command filter makes each
# sliding surface track its differentiator's x1 + lag x2 (the estimate's noise
# low-passed) with each reference's rate held to 69 % of what its input can fly.
# The gains come from a search flying case 3 in memory on seeds 0-2
# (docs/scripts/tune_case3_ca.py; README, "Beyond the paper").
base: case3.yaml
name: case3-ca
description: "Paper case 3, constant-acceleration EKF, boundary layer, command filter"

controller:
  outer: {a: [1.04, 1.295, 1.364], rho: [0.819, 2.186, 1.329]}
  inner:
    k: [0.706, 2.533, 1.663]
    tau: [0.05, 0.05, 0.05]
    b: [0.335, 0.703, 0.463]
    rho: [5.345, 6.393, 5.092]
    boundary_layer: 0.268
  differentiator: {form: critical, R: 22.062, initial: first_input}
  command_filter: {lead: 1.007, rate_limit: 0.689}
  # The acceleration feed-forward (the estimator's acceleration chain-ruled into the
  # inner references' derivatives) replaces the differentiators the command filter
  # filters: the two do not go together (README, "Beyond the paper").
  feedforward: none

estimator:
  process_model: constant_acceleration
  jerk_sigma_m_s3: 3.103
  # A wider gate and a longer run of rejections before a restart: with the defaults
  # (99.9 %, 10) the start's manoeuvres (every UAV from rest at full acceleration) made
  # six of the seven followers restart their filter in the first 2 s, each restart
  # beginning again at zero velocity.
  gate_nis: 37.215
  reinit_after_rejections: 19
