# End-to-end mode: the policy chooses a waypoint within 1 m of the ego (the MPC drives to it)
# and the CBF coefficient gamma. The waypoint is a correction of the built-in one (1 m towards
# the goal), so an untrained policy already drives to its goal. With the authors' action, the
# offset itself (waypoint_residual: false), our 1M-step run never learned to reach goals:
# success 0.00 against 0.24 for the built-in waypoint; with the correction, 0.25
# (policies/navigation_e2e.md).
asrl: 1
extends: base/navigation.yaml
name: navigation_e2e
agents:
  ego:
    nominal: {target: waypoint, horizon: 10, waypoint_range_m: 1.0, waypoint_residual: true}
