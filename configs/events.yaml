# Case 1 with scripted faults: UAV 2's camera goes blind, UAV 4's links drop
# out long enough for its autopilot's setpoint-loss failsafe (1 s), and UAV
# 3's companion process is killed and restarted. Companions take control
# back after a failsafe (never after a pilot's mode change).
base: case1.yaml
name: events
description: "Case 1: UAV 2 camera blackout, UAV 4 link outage, UAV 3 companion killed and restarted"

events:
  - {t_s: 10.0, uav: 2, kind: camera_blackout, duration_s: 2.0}
  - {t_s: 12.0, uav: 4, kind: link_outage, duration_s: 1.5, links: [uplink, downlink]}
  - {t_s: 15.0, uav: 3, kind: companion_kill}
  - {t_s: 18.0, uav: 3, kind: companion_restart}

engagement: {reengage_after_failsafe: true}

metrics: {settle_threshold_m: 1.0}
