# Case 1 over impaired links: every channel of every UAV (camera, uplink,
# downlink, ground station) loses 20 % of its datagrams, delays them
# 0.03 +- 0.02 s (so they reorder) and duplicates 1 %. Delays are simulation
# time, quantised to the 10 ms step.
base: case1.yaml
name: impaired-links
description: "Case 1, every link: loss 0.2, delay 0.03 s, jitter 0.02 s, duplicate 0.01"

links:
  camera: &impaired {loss: 0.2, delay_s: 0.03, jitter_s: 0.02, duplicate: 0.01}
  uplink: *impaired
  downlink: *impaired
  gcs: *impaired

metrics: {settle_threshold_m: 1.0}
