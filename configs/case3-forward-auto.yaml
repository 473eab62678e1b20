# case3-forward.yaml with automatic reference selection (issue 13): a follower whose
# reference has been out of sight longer than the coast time follows the best
# neighbour it does see, nearer the leader in the formation's tree, with the offset
# recomposed from the two slots, and returns to its designated reference once that
# has been in sight for the hold time (companion/reference_selection.py).
base: case3-forward.yaml
name: case3-forward-auto
description: "Paper case 3, forward cameras, automatic reference selection"

vehicle_defaults:
  reference_selection: auto

auto_reference:
  hold_time_s: 1.0
  max_tracks: 8
