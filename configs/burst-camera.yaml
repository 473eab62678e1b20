# Case 1 with a camera that goes blind in bursts (Gilbert-Elliott, per
# datagram: the camera sends one datagram per frame, 100 a second). A burst
# lasts 1 / p_exit = 30 frames (0.3 s) on average and starts with
# probability p_enter = 0.003 per frame: about 3 bursts per 10 s.
base: case1.yaml
name: burst-camera
description: "Case 1, camera Gilbert-Elliott bursts: mean 0.3 s, about 3 per 10 s"

links:
  camera:
    burst: {p_enter: 0.003, p_exit: 0.0333, loss_in_burst: 1.0}

metrics: {settle_threshold_m: 1.0}
