# Ablation mode (paper, "only adaptive"): the ego's MPC drives to its goal and the policy
# chooses only the CBF coefficient gamma of the collision barrier.
asrl: 1
extends: base/navigation.yaml
name: navigation
