# End-to-end mode: the policy chooses a waypoint within 1 m of the ego (the MPC drives to it)
# and the CBF coefficient gamma. Two deviations from the paper's end-to-end setting, each
# measured with one 1M-step run, 100 test seeds (policies/navigation_e2e.md):
# - The waypoint is a correction of the built-in one (1 m towards the goal), so an untrained
#   policy already drives to its goal. With the authors' action, the offset itself
#   (waypoint_residual: false), our run never learned to reach goals: success 0.00.
# - One frame, not the paper's 5: success / collision / return 0.31 / 0.33 / 0.672 against
#   0.25 / 0.38 / 0.623 with 5 frames (the built-in waypoint: 0.22-0.24 / 0.36-0.44). Over
#   three seeds with one frame the mean is 0.27 / 0.37 / 0.630.
asrl: 1
extends: base/navigation.yaml
name: navigation_e2e
agents:
  ego:
    nominal: {target: waypoint, horizon: 10, waypoint_range_m: 1.0, waypoint_residual: true}
training:
  frame_stack: 1
