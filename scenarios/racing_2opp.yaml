# The paper's racing training scenario, end to end: the policy chooses a Frenet local plan
# (lateral offset, target speed) and the CBF coefficients of the walls and of the opponents.
asrl: 1
extends: base/racing.yaml
name: racing_2opp
training:
  algorithm: {name: asrl, pid_kp: 1.0}   # paper Table, racing column (K_I, K_D 0.1: defaults)
