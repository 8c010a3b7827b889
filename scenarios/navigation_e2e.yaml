# End-to-end mode: the policy chooses a waypoint within 1 m of the ego (the MPC drives to it)
# and the CBF coefficient gamma.
asrl: 1
extends: base/navigation.yaml
name: navigation_e2e
agents:
  ego:
    nominal: {target: waypoint, horizon: 10, waypoint_range_m: 1.0}
