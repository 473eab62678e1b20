# The paper's case 1 with issue 12's estimator and smoother controller: the
# constant-acceleration EKF (9 states) estimates the reference's velocity without
# the constant-velocity model's lag; the sliding terms' sign() has a boundary layer;
# the Eq. (11) differentiators are critically damped at R = 15 (the paper's form
# at R = 20 peaks at about 1.5 times the noise it differentiates). Tuned on
# in-memory runs of case 3 (README, "Beyond the paper").
base: case1.yaml
name: case1-ca
description: "Paper case 1, constant-acceleration EKF, boundary layer, critically damped differentiators"

controller:
  inner: {boundary_layer: 0.2}
  differentiator: {form: critical, R: 15.0, initial: first_input}
  # The acceleration feed-forward (the estimator's acceleration chain-ruled into the
  # inner references' derivatives) is left off: in case 3 it held the followers
  # less closely (README, "Beyond the paper").
  feedforward: none

estimator:
  process_model: constant_acceleration
  jerk_sigma_m_s3: 4.0
