# The paper's case 3 with issue 12's estimator and smoother controller: the
# constant-acceleration EKF (9 states) estimates the reference's velocity without
# the constant-velocity model's lag; the sliding terms' sign() has a boundary layer;
# the Eq. (11) differentiators are critically damped; the command filter makes each
# sliding surface track its differentiator's x1 + lead lag x2 (the estimate's noise
# low-passed) with each reference's rate held to 85 % of what its input can fly.
# The gains come from a search flying case 3 in memory on seeds 0-2
# (docs/scripts/tune_case3_ca.py; README, "Beyond the paper").
base: case3.yaml
name: case3-ca
description: "Paper case 3, constant-acceleration EKF, boundary layer, command filter"

controller:
  outer: {a: [0.905, 0.934, 1.278], rho: [0.987, 1.948, 1.481]}
  inner:
    k: [0.688, 2.986, 1.026]
    tau: [0.05, 0.05, 0.05]
    b: [0.205, 0.385, 0.461]
    rho: [4.707, 5.96, 3.64]
    boundary_layer: 0.48
  differentiator: {form: critical, R: 26.406, initial: first_input}
  command_filter: {lead: 0.893, rate_limit: 0.847}
  # The acceleration feed-forward (the estimator's acceleration chain-ruled into the
  # inner references' derivatives) replaces the differentiators the command filter
  # filters: the two do not go together (README, "Beyond the paper").
  feedforward: none

estimator:
  process_model: constant_acceleration
  jerk_sigma_m_s3: 3.548
  # The search's gate and rejections before a restart: with the defaults (99.9 %, 10)
  # seeds 2 and 3 restart a follower's filter mid-flight (UAV 8 at 7.97 s, UAV 7 at
  # 15.36 s), beginning again at zero velocity; with these, none of seeds 0-3 does.
  gate_nis: 28.919
  reinit_after_rejections: 13
