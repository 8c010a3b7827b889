# The paper's racing training scenario, end to end: the policy chooses a Frenet local plan
# (lateral offset, target speed) and the CBF coefficients of the walls and of the opponents.
asrl: 1
extends: base/racing.yaml
name: racing_2opp
