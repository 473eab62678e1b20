# The paper's case 3 with forward-looking cameras (issue 13): every follower sees only
# what lies ahead, out to 30 m. Offsets in NED and fixed references, as the paper.
# Case 3's path swings its course by +-68 deg and dives at up to -72 deg, and every
# reference sits 45 deg off its follower's nose, so a narrow camera loses it most of
# the time: with +-60 deg azimuth and +-40 deg elevation a follower sees its reference
# about 30 % of the flight, and UAV 2 sees no neighbour it may follow for 9 s on end
# (docs/seeing.md). This is a wide-angle forward camera instead: +-120 deg in
# azimuth, +-70 deg in elevation, blind in the 120-degree cone behind.
base: case3.yaml
name: case3-forward
description: "Paper case 3, forward cameras (+-120 deg azimuth, +-70 deg elevation, 0.3-30 m), fixed references"

camera:
  fov_azimuth_half_deg: 120.0
  fov_elevation_half_deg: 70.0
  range_min_m: 0.3
  range_max_m: 30.0

metrics:
  settle_threshold_m: 1.0
