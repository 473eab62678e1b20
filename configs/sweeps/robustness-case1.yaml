# The robustness map of case 1: camera loss (with and without Gilbert-Elliott bursts)
# x camera delay x autopilot-link loss, seeds 0-9, one set of gains (case1.yaml's).
# Every camera datagram is delayed with 0.03 s of jitter, every uplink and downlink one
# 0.04 +- 0.03 s (so each channel reorders); bursts start with probability 0.005 per
# datagram and last 20 datagrams on average. 3 x 2 x 3 x 3 = 54 cells, 540 runs:
#   formation sweep configs/sweeps/robustness-case1.yaml --out runs/robustness-case1
#   formation sweep-report runs/robustness-case1
sweep:
  scenario: ../case1.yaml
  seeds: "0:10"
  fixed:
    metrics.settle_threshold_m: 1.0
    links.camera.jitter_s: 0.03
    links.uplink.delay_s+links.downlink.delay_s: 0.04
    links.uplink.jitter_s+links.downlink.jitter_s: 0.03
  axes:
    links.camera.loss: [0.0, 0.2, 0.4]
    links.uplink.loss+links.downlink.loss: [0.0, 0.15, 0.3]
    links.camera.delay_s: [0.0, 0.05, 0.1]
    links.camera.burst: [null, {p_enter: 0.005, p_exit: 0.05}]
