# Case 3 under the communication constraints of the paper's subject, harsher than
# impaired-links.yaml: the camera stream loses 30 % of its datagrams at random plus
# Gilbert-Elliott bursts (a burst starts with probability 0.005 per datagram and
# lasts 1 / 0.05 = 20 datagrams on average, so ~9 % of the time), and delays them
# 0.05 +- 0.03 s; the autopilot's uplink and downlink lose 25 % and delay
# 0.04 +- 0.03 s (so every channel reorders). Delays are simulation time.
base: case3.yaml
name: harsh-links-case3
description: "Case 3: camera loss 0.3 + bursts, 0.05+-0.03 s; up/downlink loss 0.25, 0.04+-0.03 s"

links:
  camera:
    loss: 0.3
    burst: {p_enter: 0.005, p_exit: 0.05}
    delay_s: 0.05
    jitter_s: 0.03
  uplink: &autopilot {loss: 0.25, delay_s: 0.04, jitter_s: 0.03}
  downlink: *autopilot

metrics: {settle_threshold_m: 1.0}
